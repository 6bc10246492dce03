"""sim_node: the task's world as a ROS 2 node (a thin adapter over :mod:`acrl_sim.world`).

Publishes the pose and constraint rewards of step t and ``/clock``; applies the action that
answers step t. Each start is a new run with a random identity, carried by the rewards, so the
rest of the graph tells it from an earlier one (a sim restarted mid-run starts a new run).
In ``lockstep`` mode (default) step t+1 happens only once the action for step t has arrived,
so a run is deterministic and no step is skipped or applied twice; its action reader is
volatile, so a restarted sim is not served the answers to an earlier run. In ``free_running``
mode it steps at ``rate_hz`` with the latest valid action (holding still before the first
one), counting the steps that had no fresh action.
"""

from __future__ import annotations

import math
import secrets
import sys
import time
from collections import deque

import numpy as np
from rclpy.duration import Duration

from acrl_sim import interfaces as itf
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node
from acrl_sim.start_gate import ready_publisher
from acrl_sim.world import ConfigError, World, load_task_config


class SimNode(AcrlNode):
    def __init__(self) -> None:
        super().__init__("sim_node")
        task_path = self.param("task_config", "", "Task YAML; empty: the installed thesis task.")
        self.mode = self.param("mode", "lockstep", "lockstep | free_running.")
        self.rate_hz = self.param("rate_hz", 50.0, "Steps per second in free_running mode.")
        period = self.param("step_period", 0.1, "Sim-time seconds per step (stamps, /clock).")
        self.max_steps = self.param("max_steps", 0, "Steps to run, then stop; 0: forever.")
        seed = self.param("seed", 0, "Seed of the random start position.")
        self.random_start = self.param("random_start", True, "Start uniformly in the square.")
        start_x = self.param("start_x", 5.0, "Start x when random_start is false.")
        start_y = self.param("start_y", 5.0, "Start y when random_start is false.")
        self.wait_counts = {
            "pose_subscribers": self.param(
                "wait_pose_subscribers", 1, "Pose subscribers to wait for before step 0."
            ),
            "reward_subscribers": self.param(
                "wait_reward_subscribers", 1, "Reward subscribers to wait for before step 0."
            ),
            "action_publishers": self.param(
                "wait_action_publishers", 1, "Action publishers to wait for before step 0."
            ),
            "ready_subscribers": self.param(
                "wait_ready_subscribers",
                0,
                "Followers that must say they hear every writer before step 0 (/acrl/ready).",
            ),
        }
        self.viz_rate_hz = self.param(
            "viz_rate_hz", 5.0, "Rate of the agent marker and path topics (0: off)."
        )
        self.path_length = self.param("path_length", 200, "Steps kept in the path topic.")
        self.resend_after = self.param(
            "resend_after", 1.0, "Lockstep: re-send the pose if no action came for this many s."
        )
        self.exit_when_done = self.param(
            "exit_when_done", True, "Shut the node down after max_steps."
        )
        self.exit_ack_timeout = self.param(
            "exit_ack_timeout", 5.0, "Before exiting, wait this long for every subscriber's ack."
        )
        if self.mode not in ("lockstep", "free_running"):
            raise FatalNodeError(
                f"parameter mode: expected lockstep or free_running, got {self.mode!r}"
            )
        if not (period > 0 and self.rate_hz > 0):
            raise FatalNodeError("parameters step_period and rate_hz must be > 0")
        try:
            self.task = load_task_config(task_path)
        except ConfigError as exc:
            raise FatalNodeError(str(exc)) from None
        self.world = World(self.task)
        self.names = self.task.region_names
        self.period_ns = round(period * 1e9)
        if self.random_start:
            self.state = self.world.random_states(np.random.default_rng(seed), 1)[0]
        else:
            self.state = np.clip([start_x, start_y], 0.0, self.task.size).astype(np.float64)
        self.step_index = 0
        self.run_id = secrets.randbelow(itf.MAX_ID)  # an identity, not a source of randomness
        self.started = False
        self.latest_action: np.ndarray | None = None
        self.fresh_action = False

        self.pose_pub = self.create_step_publisher(itf.PoseStamped, itf.POSE_TOPIC)
        self.reward_pub = self.create_step_publisher(itf.StepValues, itf.CONSTRAINT_REWARDS_TOPIC)
        # for other software's sim time; no acrl node reads it, so it carries no tag
        self.clock_pub = self.create_step_publisher(itf.Clock, itf.CLOCK_TOPIC, tagged=False)
        self.action_sub = self.create_step_subscription(
            itf.Vector3Stamped, itf.ACTION_TOPIC, self.on_action, itf.ACTION_READER_QOS
        )
        self.ready_pub = ready_publisher(self)
        self.wait_timer = self.create_timer(0.05, self.try_start)
        # visualisation (RViz / Foxglove): off the step loop, on a timer
        self.path: deque[itf.PoseStamped] = deque(maxlen=max(1, self.path_length))
        regions_pub = self.create_publisher(itf.MarkerArray, itf.REGIONS_TOPIC, itf.LATCHED_QOS)
        regions_pub.publish(
            itf.make_region_markers(self.task.regions, self.task.size, itf.step_stamp(0, 1))
        )
        if self.viz_rate_hz > 0:
            self.agent_pub = self.create_publisher(itf.Marker, itf.AGENT_MARKER_TOPIC, itf.VIZ_QOS)
            self.path_pub = self.create_publisher(itf.Path, itf.PATH_TOPIC, itf.VIZ_QOS)
            self.create_timer(1.0 / self.viz_rate_hz, self.publish_viz)
        self.step_timer = None
        self.last_pose: itf.PoseStamped | None = None
        self.last_rewards: itf.StepValues | None = None
        self.last_publish = time.monotonic()
        if self.mode == "lockstep" and self.resend_after > 0:
            self.create_timer(self.resend_after / 2, self.resend_if_stalled)
        self.get_logger().info(
            f"{self.mode} sim of {self.task.source} with {self.task.num_regions} regions, "
            f"run {self.run_id}, start ({self.state[0]:.3f}, {self.state[1]:.3f})"
        )

    # -- start-up: wait until the graph is matched so step 0 is not lost ----------------------
    def try_start(self) -> None:
        have = {
            "pose_subscribers": self.pose_pub.get_subscription_count(),
            "reward_subscribers": self.reward_pub.get_subscription_count(),
            "action_publishers": self.action_sub.get_publisher_count(),
            "ready_subscribers": self.ready_pub.get_subscription_count(),
        }
        if any(have[k] < n for k, n in self.wait_counts.items()):
            return
        self.wait_timer.cancel()
        self.started = True
        self.t_started = time.perf_counter()
        self.get_logger().info(f"graph matched {have}: starting")
        self.publish_step()
        if self.mode == "free_running":
            self.step_timer = self.create_timer(1.0 / self.rate_hz, self.free_running_tick)

    def publish_step(self) -> None:
        """Publish /clock, the pose and the constraint rewards of the current step."""
        stamp = itf.step_stamp(self.step_index, self.period_ns)
        # rewards first: they start the longer path (sim -> dual_updater -> policy)
        rewards = self.world.constraint_rewards(self.state)
        self.last_rewards = itf.make_values(
            rewards, self.names, self.run_id, self.step_index, self.period_ns
        )
        self.reward_pub.publish(self.last_rewards)
        self.last_pose = itf.make_pose(self.state[0], self.state[1], stamp)
        self.last_publish = time.monotonic()
        self.pose_pub.publish(self.last_pose, self.run_id)
        self.clock_pub.publish(itf.make_clock(stamp), self.run_id)
        self.path.append(self.last_pose)

    def publish_viz(self) -> None:
        if self.last_pose is None:
            return
        stamp = self.last_pose.header.stamp
        p = self.last_pose.pose.position
        self.agent_pub.publish(itf.make_agent_marker(p.x, p.y, stamp))
        self.path_pub.publish(itf.make_path(self.path, stamp))

    def resend_if_stalled(self) -> None:
        """A lost message would stall lock-step for good: send the step again (the dual updater
        answers with its lambda again, the policy with its action; both pair by step)."""
        waited = time.monotonic() - self.last_publish
        if self.started and self.last_pose is not None and waited > self.resend_after:
            self.count("pose_resends")
            self.last_publish = time.monotonic()
            self.reward_pub.publish(self.last_rewards)
            self.pose_pub.publish(self.last_pose, self.run_id)

    def advance(self, action: np.ndarray) -> None:
        self.state = self.world.step(self.state, action)
        self.step_index += 1
        if self.max_steps and self.step_index >= self.max_steps:
            self.finish()
            return
        self.publish_step()

    def finish(self) -> None:
        wall = time.perf_counter() - self.t_started
        self.get_logger().info(
            f"done after {self.step_index} steps at ({self.state[0]:.3f}, {self.state[1]:.3f}), "
            f"{self.step_index / wall:.1f} steps/s"
        )
        if self.step_timer is not None:
            self.step_timer.cancel()
        self.started = False
        if self.exit_when_done:
            # a slow subscriber (a recorder, a monitor) may still be catching up: a writer that
            # exits takes its unacknowledged samples with it
            for pub in (self.reward_pub, self.pose_pub, self.clock_pub):
                pub.wait_for_all_acked(Duration(seconds=self.exit_ack_timeout))
        if self.exit_when_done and not self.done.done():
            self.done.set_result(0)

    # -- actions ---------------------------------------------------------------------------
    def on_action(self, msg: itf.Vector3Stamped) -> None:
        try:
            a = np.array(itf.read_action(msg))
        except itf.BadMessage as exc:
            self.drop("action", str(exc))
            return
        if not self.started:
            self.drop("action", "no step is waiting for an action")
            return
        step = itf.stamp_ns(msg.header.stamp) / self.period_ns
        if self.mode == "free_running":  # any answer to a published step is the latest action
            self.count("actions")
            self.latest_action, self.fresh_action = a, True
        elif math.isclose(step, self.step_index, abs_tol=1e-6):
            self.count("actions")
            self.advance(a)
        else:
            self.drop("action", f"stamp of step {step:g}, current step is {self.step_index}")

    def free_running_tick(self) -> None:
        if not self.fresh_action:
            self.count("steps_without_fresh_action")
        self.fresh_action = False
        self.advance(self.latest_action if self.latest_action is not None else np.zeros(2))


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(SimNode, args))


if __name__ == "__main__":
    main()
