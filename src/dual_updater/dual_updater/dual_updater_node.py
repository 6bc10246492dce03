"""dual_updater_node: Algorithm 2's dual dynamics as a ROS 2 node (adapter over :mod:`.dual`).

It publishes lambda_0 = 0 at start-up, and for every constraint-reward message (step t) the
multiplier in force at step t + 1 (updated at the end of each epoch of T_0 steps, else
unchanged): the k-th lambda message is the multiplier of step k. Publishing one step ahead
takes the dual updater off the lock-step critical path (sim -> policy -> sim): lambda_{t+1} is
on its way while the policy answers step t. Messages are held back (in order) until
``/acrl/lambda`` has ``wait_lambda_subscribers`` subscribers, so the policy never misses one.
"""

from __future__ import annotations

import sys
from collections import deque

import numpy as np

from acrl_sim import interfaces as itf
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node
from acrl_sim.world import ConfigError, load_task_config
from dual_updater.dual import DualDynamics


class DualUpdaterNode(AcrlNode):
    def __init__(self) -> None:
        super().__init__("dual_updater_node")
        task_path = self.param("task_config", "", "Task YAML; empty: the installed thesis task.")
        eta = self.param("eta", 0.0, "Dual step size eta; 0: the task config's value (0.1).")
        epoch = self.param("epoch", 0, "Epoch length T_0 in steps; 0: the task config's (1).")
        self.wait_subscribers = self.param(
            "wait_lambda_subscribers", 1, "Hold lambda back until this many subscribers match."
        )
        try:
            task = load_task_config(task_path)
        except ConfigError as exc:
            raise FatalNodeError(str(exc)) from None
        try:
            self.dual = DualDynamics(
                task.requirements, eta or task.dual.eta, epoch or task.dual.epoch
            )
        except ValueError as exc:
            raise FatalNodeError(f"dual dynamics: {exc}") from None
        self.names = task.region_names
        self.pending: deque[itf.Float64MultiArray] = deque()
        self.pending.append(itf.make_array(self.dual.lambdas, self.names))  # lambda_0
        self.lambda_pub = self.create_publisher(
            itf.Float64MultiArray, itf.LAMBDA_TOPIC, itf.STEP_QOS
        )
        self.create_subscription(
            itf.Float64MultiArray, itf.CONSTRAINT_REWARDS_TOPIC, self.on_rewards, itf.STEP_QOS
        )
        self.create_timer(0.05, self.flush)
        self.get_logger().info(
            f"dual dynamics eta={self.dual.eta} T0={self.dual.epoch} "
            f"c={self.dual.requirements.tolist()}"
        )

    def on_rewards(self, msg: itf.Float64MultiArray) -> None:
        try:
            rewards = np.array(itf.read_array(msg, self.dual.num_constraints, "rewards"))
        except itf.BadMessage as exc:
            self.drop("rewards", str(exc))
            return
        self.dual.step(rewards)
        self.pending.append(itf.make_array(self.dual.lambdas, self.names))
        self.count("steps")
        self.flush()

    def flush(self) -> None:
        if self.lambda_pub.get_subscription_count() < self.wait_subscribers:
            return
        while self.pending:
            self.lambda_pub.publish(self.pending.popleft())


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(DualUpdaterNode, args))


if __name__ == "__main__":
    main()
