"""task_sim_node: any task of the API as a ROS 2 node (a thin adapter over its dynamics).

Publishes the state of step t (for ``diff_drive`` a ``nav_msgs/Odometry`` on ``/odom``) and
``/clock``; on the action of step t (``geometry_msgs/TwistStamped`` on ``/cmd_vel``) it steps the
task, publishes the constraint rewards of that transition as the array of step t (the dual
updater answers with lambda_{t+1}) and then the state of step t + 1. Each start is a new run
with a random identity, carried by the rewards. Its start is ``reset`` of the task with
``default_rng(seed)``: the offline evaluation's run 0 of the same seed.

Modes: ``lockstep`` (step t + 1 only once the action of step t has arrived; a stalled step is
sent again after ``resend_after`` s) and ``fixed_rate`` (a real robot's driver: it steps every
1 / ``rate_hz`` s with the latest action, counting in ``/diagnostics`` the steps without a
fresh one and ``step_gap``, the steps between the state an action answered and the step it
was applied at).
"""

from __future__ import annotations

import secrets
import sys
import time

import numpy as np
from rclpy.duration import Duration

from acrl_sim import interfaces as itf
from acrl_sim import task_messages as tm
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node
from acrl_sim.start_gate import ready_publisher
from acrl_sim.tasks.api import TaskError
from acrl_sim.tasks.registry import load_task


class TaskSimNode(AcrlNode):
    def __init__(self) -> None:
        super().__init__("task_sim_node")
        name = self.param("task", "diff_drive", "Task: a name or module:Class (acrl_sim.tasks).")
        config = self.param("task_config", "", "The task's YAML; empty: its defaults.")
        try:
            self.task = load_task(name, config or None)
        except TaskError as exc:
            raise FatalNodeError(str(exc)) from None
        state_topic, action_topic = tm.default_topics(self.task)
        self.state_topic = self.param("state_topic", state_topic, "Topic of the state.")
        self.action_topic = self.param("action_topic", action_topic, "Topic of the action.")
        self.mode = self.param("mode", "lockstep", "lockstep | fixed_rate.")
        self.rate_hz = self.param("rate_hz", 20.0, "Steps per second in fixed_rate mode.")
        self.max_steps = self.param("max_steps", 0, "Steps to run, then stop; 0: forever.")
        seed = self.param("seed", 0, "Seed of the start (the task's reset).")
        self.wait_subscribers = self.param(
            "wait_subscribers", 2, "State + reward subscribers to wait for before step 0."
        )
        self.wait_publishers = self.param(
            "wait_action_publishers", 1, "Action publishers to wait for before step 0."
        )
        self.wait_ready = self.param(
            "wait_ready_subscribers",
            0,
            "Followers that must say they hear every writer before step 0 (/acrl/ready).",
        )
        self.resend_after = self.param("resend_after", 1.0, "Lockstep: re-send a stalled step.")
        self.exit_when_done = self.param("exit_when_done", True, "Shut down after max_steps.")
        if self.mode not in ("lockstep", "fixed_rate"):
            raise FatalNodeError(
                f"parameter mode: expected lockstep or fixed_rate, got {self.mode!r}"
            )
        if self.mode == "lockstep" and tm.action_type(self.task) == "geometry_msgs/Twist":
            raise FatalNodeError("an unstamped Twist carries no step: use mode fixed_rate")
        self.period_ns = round(self.task.step_period * 1e9)
        self.state = self.task.reset(np.random.default_rng(seed), 1)[0]
        self.command = np.zeros(self.task.action_dim)
        self.step_index = 0
        self.run_id = secrets.randbelow(itf.MAX_ID)
        self.started = False
        self.latest: tuple[int | None, np.ndarray] | None = None
        self.fresh = False
        msg_type = tm.message_type(tm.state_type(self.task))
        self.state_pub = self.create_step_publisher(msg_type, self.state_topic)
        self.reward_pub = self.create_step_publisher(itf.StepValues, itf.CONSTRAINT_REWARDS_TOPIC)
        # for other software's sim time; no acrl node reads it, so it carries no tag
        self.clock_pub = self.create_step_publisher(itf.Clock, itf.CLOCK_TOPIC, tagged=False)
        self.action_sub = self.create_step_subscription(
            tm.message_type(tm.action_type(self.task)),
            self.action_topic,
            self.on_action,
            itf.ACTION_READER_QOS,
        )
        self.last: list = []
        self.last_publish = time.monotonic()
        self.ready_pub = ready_publisher(self)
        self.wait_timer = self.create_timer(0.05, self.try_start)
        if self.mode == "lockstep" and self.resend_after > 0:
            self.create_timer(self.resend_after / 2, self.resend_if_stalled)
        self.get_logger().info(
            f"{self.mode} {self.task.name} sim, run {self.run_id}, state on {self.state_topic}, "
            f"action on {self.action_topic}"
        )

    def try_start(self) -> None:
        subs = self.state_pub.get_subscription_count() + self.reward_pub.get_subscription_count()
        if (
            subs < self.wait_subscribers
            or self.action_sub.get_publisher_count() < self.wait_publishers
            or self.ready_pub.get_subscription_count() < self.wait_ready
        ):
            return
        self.wait_timer.cancel()
        self.started, self.t_started = True, time.perf_counter()
        self.publish(None)
        if self.mode == "fixed_rate":
            self.create_timer(1.0 / self.rate_hz, self.tick)

    def publish(self, rewards: np.ndarray | None) -> None:
        """The rewards of the transition into this step (none at step 0), the state, /clock."""
        msgs: list = []
        if rewards is not None:
            arr = itf.make_values(
                rewards,
                self.task.constraint_names,
                self.run_id,
                self.step_index - 1,
                self.period_ns,
            )
            self.reward_pub.publish(arr)
            msgs.append((self.reward_pub, arr))
        state = tm.make_state(
            self.task, self.state, self.step_index, self.period_ns, self.run_id, self.command
        )
        self.state_pub.publish(state, self.run_id)
        msgs.append((self.state_pub, state))
        self.clock_pub.publish(
            itf.make_clock(itf.step_stamp(self.step_index, self.period_ns)), self.run_id
        )
        self.last, self.last_publish = msgs, time.monotonic()

    def resend_if_stalled(self) -> None:
        if self.started and time.monotonic() - self.last_publish > self.resend_after:
            self.count("resends")
            for pub, msg in self.last:
                pub.publish(msg, self.run_id)
            self.last_publish = time.monotonic()

    def advance(self, action: np.ndarray) -> None:
        a = self.task.clip_actions(action)
        s2 = self.task.step(self.state[None], a)
        r = self.task.constraint_rewards(self.state[None], a, s2)[0]
        self.state, self.command = s2[0], a[0]
        self.step_index += 1
        self.count("steps")
        if self.max_steps and self.step_index >= self.max_steps:
            self.publish(r)
            self.finish()
            return
        self.publish(r)

    def finish(self) -> None:
        wall = time.perf_counter() - self.t_started
        self.get_logger().info(
            f"done after {self.step_index} steps, {self.step_index / wall:.1f}/s"
        )
        self.started = False
        for pub in (self.reward_pub, self.state_pub):
            pub.wait_for_all_acked(Duration(seconds=5.0))
        if self.exit_when_done and not self.done.done():
            self.done.set_result(0)

    def on_action(self, msg) -> None:
        try:
            step, a = tm.read_action(self.task, msg, self.period_ns)
        except itf.BadMessage as exc:
            self.drop("action", str(exc))
            return
        if not self.started:
            self.drop("action", "no step is waiting for an action")
            return
        if self.mode == "fixed_rate":
            self.latest, self.fresh = (step, a), True
            self.count("actions")
        elif step == self.step_index:
            self.count("actions")
            self.advance(a)
        else:
            self.drop("action", f"of step {step}, the current step is {self.step_index}")

    def tick(self) -> None:
        if not self.started:
            return
        if not self.fresh:
            self.count("steps_without_fresh_action")
        self.fresh = False
        if self.latest is None:
            self.advance(
                np.zeros(self.task.action_dim).clip(self.task.action_low, self.task.action_high)
            )
            return
        step, a = self.latest
        if step is not None:
            self.count("step_gap", self.step_index - step)
        self.advance(a)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(TaskSimNode, args))


if __name__ == "__main__":
    main()
