"""task_policy_node: a task policy file as a ROS 2 node (a thin adapter over its numpy core).

Reads the task's state (for ``diff_drive`` ``nav_msgs/Odometry`` on ``/odom``) and answers each
step with the policy's action (``geometry_msgs/TwistStamped`` on ``/cmd_vel``) stamped with that
step. An expert policy pairs the state of step t with lambda_t from ``/acrl/lambda`` by step
(lambda_0 = 0 at step 0, as Algorithm 2 defines it); a lambda-free one (memoryless or recurrent)
needs nothing else, and a recurrent one starts a fresh memory at every state of step 0. A state
sent again for a step already answered gets the same action again (the memory advances once per
step). Swap the expert for a distilled policy by changing ``policy`` alone.
"""

from __future__ import annotations

import sys

import numpy as np

from acrl_policy.policy_file import PolicyFileError
from acrl_policy.task_policy import load_task_policy
from acrl_sim import interfaces as itf
from acrl_sim import task_messages as tm
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node
from acrl_sim.start_gate import StartGate
from acrl_sim.tasks.api import TaskError
from acrl_sim.tasks.registry import load_task


class TaskPolicyNode(AcrlNode):
    def __init__(self) -> None:
        super().__init__("task_policy_node")
        name = self.param("task", "diff_drive", "Task: a name or module:Class (acrl_sim.tasks).")
        config = self.param("task_config", "", "The task's YAML; empty: its defaults.")
        path = self.param("policy", "", "Policy file (.json) of the task: expert or lambda-free.")
        self.deterministic = self.param("deterministic", True, "Act with the mean action.")
        seed = self.param("seed", 0, "Seed of the action noise (deterministic false).")
        try:
            self.task = load_task(name, config or None)
            self.policy = load_task_policy(path, self.task)
        except (TaskError, PolicyFileError) as exc:
            raise FatalNodeError(str(exc)) from None
        state_topic, action_topic = tm.default_topics(self.task)
        self.state_topic = self.param("state_topic", state_topic, "Topic of the state.")
        self.action_topic = self.param("action_topic", action_topic, "Topic of the action.")
        self.period_ns = round(self.task.step_period * 1e9)
        self.rng = np.random.default_rng(seed)
        self.memory = self.policy.initial_memory(1)
        self.answered: dict[int, object] = {}  # step -> the action sent (re-sent states)
        self.waiting: dict[int, np.ndarray] = {}  # states of steps whose lambda has not come
        self.lambdas: dict[int, np.ndarray] = {}
        self.run: int | None = None
        self.m = self.task.num_constraints
        self.action_pub = self.create_step_publisher(
            tm.message_type(tm.action_type(self.task)), self.action_topic
        )
        # an action is sent for the run of the state it answers (the run its tag names)
        self.state_reader = self.create_step_subscription(
            tm.message_type(tm.state_type(self.task)), self.state_topic, self.on_state
        )
        readers = {self.state_topic: self.state_reader}
        if self.policy.is_expert:
            readers[itf.LAMBDA_TOPIC] = self.create_step_subscription(
                itf.StepValues, itf.LAMBDA_TOPIC, self.on_lambda
            )
        self.gate = StartGate(self, readers)
        self.get_logger().info(
            f"{self.policy.kind} policy {path} ({self.policy.sha256[:12]}) on {self.task.name}: "
            f"{self.state_topic} -> {self.action_topic}"
        )

    def on_lambda(self, msg: itf.StepValues) -> None:
        try:
            run, step, values = itf.read_lambda(msg, self.task.constraint_names, self.period_ns)
        except itf.BadMessage as exc:
            self.drop("lambda", str(exc))
            return
        if run != self.run:
            if step > 1:
                self.drop("lambda", f"step {step} of run {run}, not the current run {self.run}")
                return
            self.run, self.lambdas = run, {}  # a new run's first multipliers
        self.lambdas[step] = np.array(values)
        if step in self.waiting:
            self.act(step, self.waiting.pop(step))

    def on_state(self, msg) -> None:
        try:
            step, state = tm.read_state(self.task, msg, self.period_ns)
        except itf.BadMessage as exc:
            self.drop("state", str(exc))
            return
        if step == 0:  # a new run: fresh memory, lambda_0 = 0
            self.memory = self.policy.initial_memory(1)
            self.answered, self.waiting = {}, {}
        if step in self.answered:
            self.count("repeated_states")
            self.action_pub.publish(self.answered[step], self.state_reader.last_run)
            return
        if not self.policy.is_expert or step == 0 or step in self.lambdas:
            self.act(step, state)
        else:
            self.waiting[step] = state

    def act(self, step: int, state: np.ndarray) -> None:
        lam = None
        if self.policy.is_expert:
            lam = np.zeros((1, self.m)) if step == 0 else self.lambdas.pop(step)[None]
        f = self.task.features(state[None])
        a = self.policy.act(f, lam, self.rng, self.deterministic, memory=self.memory)[0]
        run = self.state_reader.last_run
        msg = tm.make_action(self.task, a, step, self.period_ns, run)
        self.action_pub.publish(msg, run)
        self.answered = {step: msg}
        self.count("actions")


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(TaskPolicyNode, args))


if __name__ == "__main__":
    main()
