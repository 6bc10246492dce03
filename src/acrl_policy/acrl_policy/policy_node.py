"""policy_node: serves a policy file on the graph (a thin adapter over :mod:`.policy_file`).

An **expert** file acts on (s_t, lambda_t): the pose of step t (its stamp) is paired with the
multiplier of step t (the step it carries), never by count; multipliers of another run, of a
step already answered, or contradicting one held are counted and dropped
(:class:`~.step_memory.LambdaByStep`). A **distilled** file acts on s_t alone and does not
subscribe to lambda. A **recurrent** file acts on the pose history, also without lambda: its
memory advances once per step, keyed by the step in the pose's stamp, and restarts on a pose
of step 0; a pose that skips steps or arrives out of order is counted and logged, never
absorbed (:mod:`.step_memory`). A recurrent policy started while a run is under way is served
the sim's last 1,000 poses: from step 0 it rebuilds its memory and carries on; otherwise it
exits with one line naming the step. Which one runs is decided by the file, so the three-way
swap is a change of the ``policy_file`` parameter on the same topics. The action is a unit vector
stamped with the stamp of the pose it answers.
"""

from __future__ import annotations

import sys

import numpy as np

from acrl_policy.policy_file import KINDS, PolicyFileError, load_policy
from acrl_policy.step_memory import LambdaByStep, StepMemory
from acrl_sim import interfaces as itf
from acrl_sim.node_base import AcrlNode, FatalNodeError, ReaderWait, run_node
from acrl_sim.start_gate import StartGate
from acrl_sim.world import ConfigError, load_task_config


class PolicyNode(AcrlNode):
    def __init__(self) -> None:
        super().__init__("policy_node")
        policy_path = self.param("policy_file", "", "Policy JSON (weights beside it). Required.")
        task_path = self.param("task_config", "", "Task YAML; empty: the installed thesis task.")
        self.deterministic = self.param(
            "deterministic", False, "Act with the mean action instead of sampling (thesis)."
        )
        seed = self.param("seed", 0, "Seed of the action noise.")
        self.wait_subscribers = self.param(
            "wait_action_subscribers",
            1,
            "Hold the first action back until this many subscribers match (a reader lost "
            "later is counted, not waited for).",
        )
        expect = self.param(
            "expect_kind",
            "",
            "Refuse a policy file not of this kind (expert/distilled/recurrent; '': any).",
        )
        period = self.param(
            "step_period", 0.1, "Sim-time seconds per step, as the sim's (pose stamp -> step)."
        )
        if not policy_path:
            raise FatalNodeError("parameter policy_file is required (a policy .json file)")
        if expect not in ("", *KINDS):
            raise FatalNodeError(
                f"parameter expect_kind {expect!r}: expected one of {', '.join(KINDS)}"
            )
        if period <= 0:
            raise FatalNodeError("parameter step_period must be > 0")
        self.period_ns = round(period * 1e9)
        try:
            task = load_task_config(task_path)
            self.policy = load_policy(policy_path, task=task)
        except (ConfigError, PolicyFileError) as exc:
            raise FatalNodeError(str(exc)) from None
        if expect and self.policy.kind != expect:
            raise FatalNodeError(
                f"{policy_path}: a {self.policy.kind} policy file, but {expect} is required"
            )
        self.m, self.names = task.num_regions, task.region_names
        self.rng = np.random.default_rng(seed)
        self.memory = (
            StepMemory(self.policy, self.rng, self.deterministic)
            if self.policy.is_recurrent
            else None
        )
        self.poses: dict[int, tuple[itf.Time, np.ndarray]] = {}  # waiting for their lambda
        self.lambdas = LambdaByStep()
        self.seen_pose = False
        self.last_answer: itf.Vector3Stamped | None = None
        self.action_pub = self.create_step_publisher(itf.Vector3Stamped, itf.ACTION_TOPIC)
        self.action_readers = ReaderWait(self, self.action_pub, self.wait_subscribers)
        # latched: a recorder writes it into the bag, so a bag says which policy made it
        self.info_pub = self.create_publisher(itf.String, itf.POLICY_INFO_TOPIC, itf.LATCHED_QOS)
        self.info_pub.publish(
            itf.make_policy_info(
                itf.provenance(self.policy.kind, self.policy.sha256, task.to_dict())
            )
        )
        readers = {}
        if self.policy.is_expert:
            readers[itf.LAMBDA_TOPIC] = self.create_step_subscription(
                itf.StepValues, itf.LAMBDA_TOPIC, self.on_lambda
            )
        # an action is sent for the run of the pose it answers (the run its tag names)
        self.pose_reader = readers[itf.POSE_TOPIC] = self.create_step_subscription(
            itf.PoseStamped, itf.POSE_TOPIC, self.on_pose
        )
        self.gate = StartGate(self, readers)
        self.create_timer(0.05, self.act)
        self.get_logger().info(
            f"serving {self.policy.kind} policy {policy_path} "
            f"({'sampled' if not self.deterministic else 'deterministic'} actions)"
        )

    def on_pose(self, msg: itf.PoseStamped) -> None:
        if self.done.done():
            return
        try:
            state = np.array(itf.read_pose(msg))
        except itf.BadMessage as exc:
            self.drop("pose", str(exc))
            return
        try:
            step = itf.read_step(msg.header.stamp, self.period_ns)
        except itf.BadMessage as exc:
            self.drop("pose", str(exc))
            return
        first, self.seen_pose = not self.seen_pose, True
        if self.last_answer is not None and msg.header.stamp == self.last_answer.header.stamp:
            # the sim re-sent a step: the same answer
            self.action_pub.publish(self.last_answer, self.pose_reader.last_run)
            self.count("repeated_actions")
            return
        if self.memory is not None and first and step != 0:
            self.get_logger().error(
                f"joined a run at step {step} without its poses since step 0: the recurrent "
                "memory cannot be rebuilt; restart the run"
            )
            self.done.set_result(1)
            return
        if self.policy.is_expert:
            if step in self.poses:
                self.count("duplicate_poses")  # re-sent while still waiting for its lambda
                return
            if 0 < step <= self.lambdas.answered:
                self.drop(
                    "stale_pose",
                    f"pose of step {step}, step {self.lambdas.answered} is answered already",
                )
                return
        self.poses[step] = (msg.header.stamp, state)
        self.act()

    def on_lambda(self, msg: itf.StepValues) -> None:
        try:
            run, step, values = itf.read_lambda(msg, self.names, self.period_ns)
        except itf.BadMessage as exc:
            self.drop("lambda", str(exc))
            return
        lam = np.array(values)
        held, last = self.lambdas.run, self.lambdas.answered
        event = self.lambdas.add(run, step, lam)
        if event == "run_start" and held is not None:
            self.count("run_starts")
            self.get_logger().info(f"new run {run}: run {held} ended after step {last}")
        elif event == "repeated":
            self.count("repeated_lambdas")
        elif event == "stale":
            self.count("stale_lambdas")  # a re-send of a step already answered
        elif event == "conflict":
            self.drop(
                "lambda",
                f"step {step} of run {run}: {values}, but the multiplier of "
                f"that step is already {self.lambdas.lambdas[step].tolist()}",
            )
        elif event == "other_run":
            self.drop("lambda", f"step {step} of run {run}, not of the current run {held}")
        self.act()

    def act(self) -> None:
        if not self.poses or not self.action_readers.open():
            return  # an action published before the sim matches would be lost
        for step in sorted(self.poses):
            if step not in self.poses:
                continue  # skipped below
            stamp, state = self.poses[step]
            if self.memory is not None:
                del self.poses[step]
                a = self.recurrent_action(step, state)
                if a is None:
                    continue
            elif self.policy.is_expert:
                lam = self.lambdas.take(step)
                if lam is None:
                    continue  # its multiplier is not here yet
                for s in [s for s in self.poses if s <= step]:
                    if s < step:  # an older pose whose multiplier never came: obsolete
                        self.count("skipped_poses")
                    del self.poses[s]
                a = self.policy.act(state[None], lam[None], self.rng, self.deterministic)[0]
            else:
                del self.poses[step]
                a = self.policy.act(state[None], None, self.rng, self.deterministic)[0]
            self.last_answer = itf.make_action(a[0], a[1], stamp)
            self.action_pub.publish(self.last_answer, self.pose_reader.last_run)
            self.count("actions")

    def recurrent_action(self, step: int, state: np.ndarray) -> np.ndarray | None:
        """Advance the recurrent memory by the pose of ``step``, or count and log why it
        cannot be (the memory is never advanced by a pose out of sequence)."""
        expected = self.memory.next_step
        event, a = self.memory.on_pose(step, state)
        if event == "run_start":
            self.count("run_starts")
        elif event == "gap":
            self.drop(
                "pose_gap",
                f"pose of step {step} after step {expected - 1}: steps {expected}..{step - 1} "
                "are missing; the recurrent memory cannot skip them, waiting for a new run "
                "(step 0)",
            )
        elif event == "stale":
            self.drop("stale_pose", f"pose of step {step}, the memory is at step {expected}")
        elif event == "no_history":
            self.drop(
                "pose_without_history",
                f"pose of step {step} without its run's poses since step 0; waiting for a new "
                "run (step 0)",
            )
        return a


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(PolicyNode, args))


if __name__ == "__main__":
    main()
