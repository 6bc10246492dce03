"""dual_updater_node: Algorithm 2's dual dynamics as a ROS 2 node (adapter over :mod:`.dual`).

For the rewards of step t of a run it publishes the multiplier in force at step t + 1
(updated at the end of each epoch of T_0 steps, else unchanged), stamped with that step and
the run; the rewards of step 0 also bring lambda_0 = 0. Publishing one step ahead takes the
dual updater off the lock-step critical path (sim -> policy -> sim): lambda_{t+1} is on its way
while the policy answers step t. Rewards are applied by step, exactly once and in order
(:class:`~dual_updater.dual.RunDual`): a re-sent step is answered again with the same
multipliers, a new run (another run identity at step 0) starts again from lambda_0 = 0.

After every step its state is saved in ``state_dir`` under the run's identity
(:mod:`.state_file`). A dual updater killed and started again with the same command is served
the sim's last 1,000 rewards: it finds the run's saved state and carries on exactly (a step it
had applied is answered again with the same multipliers). Without a saved state it recomputes
the run if the rewards reach back to step 0; otherwise lambda cannot be known, and it exits
with one line naming the run and the step. Messages are held back (in order) until
``/acrl/lambda`` has ``wait_lambda_subscribers`` subscribers, once (:class:`ReaderWait`).
"""

from __future__ import annotations

import sys
from collections import deque

import numpy as np

from acrl_sim import interfaces as itf
from acrl_sim.node_base import AcrlNode, FatalNodeError, ReaderWait, run_node
from acrl_sim.start_gate import StartGate
from acrl_sim.tasks.api import TaskError
from acrl_sim.tasks.registry import load_task
from acrl_sim.world import ConfigError, load_task_config
from dual_updater.dual import RunDual
from dual_updater.state_file import StateFile, StateFileError, default_dir


class DualUpdaterNode(AcrlNode):
    def __init__(self) -> None:
        super().__init__("dual_updater_node")
        task_path = self.param("task_config", "", "Task YAML; empty: the installed thesis task.")
        task_name = self.param(
            "task",
            "",
            "A task of the API (acrl_sim.tasks: name or module:Class); empty: the "
            "thesis task of task_config. Its requirements (plus its execution margin), eta, T_0.",
        )
        eta = self.param("eta", 0.0, "Dual step size eta; 0: the task config's value (0.1).")
        epoch = self.param("epoch", 0, "Epoch length T_0 in steps; 0: the task config's (1).")
        self.wait_subscribers = self.param(
            "wait_lambda_subscribers",
            1,
            "Hold the first lambda back until this many subscribers match (a reader lost "
            "later is counted, not waited for).",
        )
        state_dir = self.param(
            "state_dir", "", "Folder of the runs' saved states; '': $ROS_HOME/acrl/dual_updater."
        )
        self.save_state = self.param(
            "save_state", True, "Save the state after every step (to resume after a crash)."
        )
        period = self.param(
            "step_period",
            0.1,
            "Sim-time seconds per step, as the sim's (lambda's stamps); with task, the task's.",
        )
        self.state_dir = state_dir or str(default_dir())
        self.state: StateFile | None = None
        try:
            if task_name:
                api = load_task(task_name, task_path or None)
                c, names = api.dual_requirements, list(api.constraint_names)
                period = api.step_period
                eta, epoch = eta or api.spec.eta, epoch or api.spec.epoch
            else:
                task = load_task_config(task_path)
                c, names = task.requirements, task.region_names
                eta, epoch = eta or task.dual.eta, epoch or task.dual.epoch
        except (ConfigError, TaskError) as exc:
            raise FatalNodeError(str(exc)) from None
        try:
            self.dual = RunDual(c, eta, epoch)
        except ValueError as exc:
            raise FatalNodeError(f"dual dynamics: {exc}") from None
        self.names = names
        if period <= 0:
            raise FatalNodeError("parameter step_period must be > 0")
        self.period_ns = round(period * 1e9)
        self.pending: deque[itf.StepValues] = deque()
        self.lambda_pub = self.create_step_publisher(itf.StepValues, itf.LAMBDA_TOPIC)
        self.lambda_readers = ReaderWait(self, self.lambda_pub, self.wait_subscribers)
        rewards = self.create_step_subscription(
            itf.StepValues, itf.CONSTRAINT_REWARDS_TOPIC, self.on_rewards
        )
        self.gate = StartGate(self, {itf.CONSTRAINT_REWARDS_TOPIC: rewards})
        # the state files carry a MAC under the graph's key where there is one
        self._mac = self.authenticator.mac if self.authenticator is not None else None
        self.create_timer(0.05, self.flush)
        d = self.dual.dual
        self.get_logger().info(
            f"dual dynamics eta={d.eta} T0={d.epoch} c={d.requirements.tolist()}"
        )

    def on_rewards(self, msg: itf.StepValues) -> None:
        if self.done.done():
            return
        try:
            run, step, values = itf.read_values(msg, self.names, "rewards", self.period_ns)
        except itf.BadMessage as exc:
            self.drop("rewards", str(exc))
            return
        previous = (self.dual.run, self.dual.next_step)
        if run != self.dual.run and step > 0 and self.save_state:
            self.resume(run, step)
        event, out = self.dual.on_rewards(run, step, np.array(values))
        if event == "no_history":
            self.get_logger().error(
                f"joined run {run} at step {step} with no saved state of it in {self.state_dir}: "
                "lambda needs the run's rewards since step 0, which the graph no longer holds; "
                "restart the run"
            )
            self.done.set_result(1)
            return
        if event == "run_start":
            if previous[0] is not None:
                self.get_logger().warning(
                    f"new run {run} at step 0: run {previous[0]} ended after step {previous[1] - 1}"
                )
                self.count("run_starts")
            if self.state is not None:
                self.state.remove()  # the earlier run's
            self.state = StateFile(self.state_dir, run, self._mac) if self.save_state else None
        elif event == "repeated":
            self.count("repeated_rewards")
        elif event == "ahead":
            self.drop("rewards", f"step {step} of run {run}, but step {previous[1]} is next")
        elif event == "other_run":
            self.drop("rewards", f"step {step} of run {run}, not of the current run {previous[0]}")
        if event in ("run_start", "applied"):
            self.count("steps")
        for s, lam in out:
            self.pending.append(itf.make_values(lam, self.names, run, s, self.period_ns))
        self.flush()
        if self.state is not None and event in ("run_start", "applied"):
            _, next_step, lam, acc = self.dual.state()
            try:
                self.state.save(next_step, lam, acc)  # after the multipliers went out
            except (StateFileError, OSError) as exc:
                self.get_logger().error(f"{exc}: the run's state is no longer saved")
                self.count("state_refused")
                self.state = None

    def resume(self, run: int, step: int) -> None:
        """Take up run ``run`` from its saved state, if this machine has one."""
        state = StateFile(self.state_dir, run, self._mac)
        try:
            saved = state.load(self.dual.dual.num_constraints)
        except StateFileError as exc:
            self.get_logger().error(f"{exc}: not resuming run {run}")
            return
        if saved is None:
            return
        next_step, lam, acc = saved
        self.dual.restore(run, next_step, lam, acc)
        self.state = state
        self.count("resumed")
        self.get_logger().warning(
            f"resumed run {run} at step {next_step} from {state.path} "
            f"(lambda {lam.tolist()}); rewards of step {step} came first"
        )

    def flush(self) -> None:
        if not self.pending or not self.lambda_readers.open():
            return
        while self.pending:
            self.lambda_pub.publish(self.pending.popleft())


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(DualUpdaterNode, args))


if __name__ == "__main__":
    main()
