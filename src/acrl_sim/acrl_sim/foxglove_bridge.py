"""foxglove_bridge: the live graph (or a bag replayed with ``play``) in the Foxglove app.

A thin adapter over :mod:`acrl_sim.live_view`: it subscribes to the pose, the action and
lambda, and serves them over foxglove-sdk's WebSocket server (the app's "Foxglove WebSocket"
connection, ``ws://127.0.0.1:8765`` by default) as JSON channels, each payload with its step,
plus a ``foxglove.SceneUpdate`` of the square, the regions, the agent and its path. Open the
shipped layout (``share/acrl_sim/config/foxglove_layout.json``) in the app for a 3D panel and
plots of each region's running time fraction against c_i and of lambda.

It is off the lock-step path: nothing waits for its answer (``run_graph --foxglove`` counts it
among the subscribers the nodes wait for before step 0, so it is served a run from its start).
It runs at niceness 19 (``nice``), so on a busy machine the graph's nodes go first; it has no
per-message callback: a timer (``poll_hz``) takes what its readers hold in batches, and their
queues (``queue_depth``) and each client's (``client_backlog``) are deep enough to catch up
after a run at full speed without losing a message. The scene goes out on a wall-clock timer
(``scene_rate_hz``), only while a client is subscribed. ``bench/graph_rate.py`` measures the
graph with and without it.

    ros2run acrl_sim foxglove_bridge [--ros-args -p port:=8765 -p task_config:=TASK.yaml]

With ``task:=NAME`` (a task of :mod:`acrl_sim.tasks`, e.g. ``diff_drive``) it follows a task
graph instead: the task's state and action topics (``/odom``, ``/cmd_vel`` for
``diff_drive``; ``state_topic`` / ``action_topic`` remap them), the constraint rewards and
lambda, served as :mod:`acrl_sim.task_live_view` says; the step period is the task's.

    ros2run acrl_sim foxglove_bridge --ros-args -p task:=diff_drive [-p task_config:=T.yaml]
"""

from __future__ import annotations

import json
import os
import sys

import foxglove
import rclpy
from foxglove.channels import SceneUpdateChannel
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from acrl_sim import interfaces as itf
from acrl_sim import task_messages as tm
from acrl_sim.live_view import LiveView, is_loopback
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node
from acrl_sim.start_gate import StartGate
from acrl_sim.task_live_view import TaskLiveView
from acrl_sim.tasks.api import TaskError
from acrl_sim.tasks.registry import load_task
from acrl_sim.world import ConfigError, load_task_config

CHANNELS = {
    "pose": "/acrl/pose",
    "action": "/acrl/action",
    "lambda": "/acrl/lambda",
    "time_fraction": "/acrl/time_fraction",
}
#: the channels with ``task:=NAME``
TASK_CHANNELS = {
    "state": "/acrl/state",
    "command": "/acrl/command",
    "lambda": "/acrl/lambda",
    "requirements": "/acrl/requirements",
}
SCENE_CHANNEL = "/acrl/scene"
POSE_WARNINGS = {
    "pose_gaps": "steps missing; the time fraction now counts from this step",
    "dropped_stale_poses": "older than the run on view, dropped",
}


class SubscriptionLog:
    """The server's listener: logs each client's (un)subscription (called from its threads)."""

    def __init__(self, logger, context) -> None:
        self.logger, self.context = logger, context

    def on_subscribe(self, client, channel) -> None:
        if self.context.ok():  # the node's logger is gone once rclpy shut down
            self.logger.info(f"client {client.id} subscribed to {channel.topic}")

    def on_unsubscribe(self, client, channel) -> None:
        if self.context.ok():
            self.logger.info(f"client {client.id} unsubscribed from {channel.topic}")


class FoxgloveBridge(AcrlNode):
    def __init__(self) -> None:
        super().__init__("foxglove_bridge")
        task_name = self.param("task", "", "A task of the task API; empty: the thesis graph.")
        task_path = self.param(
            "task_config", "", "Task YAML; empty: the installed thesis task (or the task's own)."
        )
        state_topic = self.param("state_topic", "", "With task: its state topic (empty: default).")
        action_topic = self.param(
            "action_topic", "", "With task: its action topic (empty: the task's default)."
        )
        expect_lambda = self.param(
            "expect_lambda", True, "A dual updater runs: hear it before step 0 (/acrl/ready)."
        )
        host = self.param("host", "127.0.0.1", "Address the WebSocket server binds to.")
        public = self.param(
            "public",
            False,
            "Serve on a non-loopback host: anyone who reaches it may connect (no authentication).",
        )
        port = self.param("port", 8765, "WebSocket port (0: any free port, logged).")
        period = self.param("step_period", 0.1, "Sim-time seconds per step (pose stamp -> step).")
        rate = self.param("scene_rate_hz", 10.0, "Scene updates per wall-clock second (0: off).")
        path_length = self.param("path_length", 200, "Poses kept in the scene's path.")
        poll_hz = self.param("poll_hz", 50.0, "Batches of received messages taken per second.")
        queue_depth = self.param("queue_depth", 20000, "Messages each reader holds until taken.")
        backlog = self.param(
            "client_backlog", 100000, "Messages queued per client before the oldest is dropped."
        )
        niceness = self.param(
            "nice", 19, "Scheduling niceness added to this process: the graph's nodes go first."
        )
        if niceness:
            os.nice(niceness)
        if not (public or is_loopback(host)):
            raise FatalNodeError(
                f"host {host} is not a loopback address and the stream has no authentication: "
                "set public:=true (run_graph, main_job: --foxglove-public) to serve it anyway"
            )
        if not (period > 0 and poll_hz > 0 and queue_depth > 0):
            raise FatalNodeError("parameters step_period, poll_hz and queue_depth must be > 0")
        try:
            if task_name:
                self.task = load_task(task_name, task_path or None)
                period = self.task.step_period
                self.view = TaskLiveView(self.task, round(period * 1e9), path_length)
                self.m, self.names = self.task.num_constraints, self.task.constraint_names
            else:
                self.task = load_task_config(task_path)
                self.view = LiveView(self.task, round(period * 1e9), path_length)
                self.m, self.names = self.task.num_regions, self.task.region_names
        except (ConfigError, TaskError) as exc:
            raise FatalNodeError(str(exc)) from None
        self.period_ns = round(period * 1e9)
        names = TASK_CHANNELS if task_name else CHANNELS
        try:
            self.server = foxglove.start_server(
                name="acrl",
                host=host,
                port=port,
                server_listener=SubscriptionLog(self.get_logger(), self.context),
                message_backlog_size=backlog,
            )
        except Exception as exc:  # noqa: BLE001 - the SDK raises its own error types
            raise FatalNodeError(f"foxglove server on {host}:{port}: {exc}") from None
        self.channels = {
            key: foxglove.Channel(
                topic,
                schema=foxglove.Schema(
                    name=f"acrl.{key}",
                    encoding="jsonschema",
                    data=json.dumps(schema).encode(),
                ),
                message_encoding="json",
            )
            for (key, topic), schema in zip(
                names.items(), self.view.schemas().values(), strict=True
            )
        }
        self.scene = SceneUpdateChannel(SCENE_CHANNEL)
        # said before the readers exist: once the graph sees them matched, the line is written
        self.get_logger().info(
            f"serving ws://{host}:{self.server.port} (Foxglove WebSocket): "
            f"{', '.join([*names.values(), SCENE_CHANNEL])}"
        )
        # The readers live on a node no executor spins: a timer takes what they hold in batches
        # (no per-message callback). Deeper than the writers' history, so a bridge that
        # falls behind while the graph runs at full speed catches up without losing a message.
        self.reader = rclpy.create_node("foxglove_bridge_reader", context=self.context)
        qos = QoSProfile(
            history=HistoryPolicy.KEEP_LAST,
            depth=queue_depth,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        if task_name:
            default_state, default_action = tm.default_topics(self.task)
            topics = (
                (itf.StepValues, itf.LAMBDA_TOPIC, self.on_lambda),
                (itf.StepValues, itf.CONSTRAINT_REWARDS_TOPIC, self.on_task_rewards),
                (
                    tm.message_type(tm.state_type(self.task)),
                    state_topic or default_state,
                    self.on_task_state,
                ),
                (
                    tm.message_type(tm.action_type(self.task)),
                    action_topic or default_action,
                    self.on_task_command,
                ),
            )
        else:
            topics = (
                (itf.StepValues, itf.LAMBDA_TOPIC, self.on_lambda),
                (itf.PoseStamped, itf.POSE_TOPIC, self.on_pose),
                (itf.Vector3Stamped, itf.ACTION_TOPIC, self.on_action),
            )
        self.readers = [
            (self.reader.create_subscription(t, topic, _never_called, qos), handler)
            for t, topic, handler in topics
        ]
        gated = {sub.topic_name: sub for sub, _ in self.readers}
        if not expect_lambda:
            gated.pop(itf.LAMBDA_TOPIC)
        self.gate = StartGate(self, gated)
        self.create_timer(1.0 / poll_hz, self.take_all)
        if rate > 0:
            self.create_timer(1.0 / rate, self.publish_scene)

    def take_all(self) -> None:
        """Hand every message the readers hold to its handler, topic by topic, in order."""
        for sub, handler in self.readers:
            while self.context.ok():  # not once a signal has shut the context down
                try:
                    with sub.handle:
                        taken = sub.handle.take_message(sub.msg_type, sub.raw)
                except Exception:  # noqa: BLE001 - destroyed under us while shutting down
                    if self.context.ok():
                        raise
                    return
                if taken is None:
                    break
                handler(*taken)

    def _step(self, stamp: itf.Time, what: str) -> int | None:
        try:
            return itf.read_step(stamp, self.period_ns)
        except itf.BadMessage as exc:
            self.drop(what, str(exc))
            return None

    def _log(self, key: str, payload: dict) -> None:
        self.channels[key].log(payload, log_time=self.view.log_time(payload["step"]))

    def on_pose(self, msg: itf.PoseStamped, _info=None) -> None:
        try:
            x, y = itf.read_pose(msg)
        except itf.BadMessage as exc:
            return self.drop("pose", str(exc))
        step = self._step(msg.header.stamp, "pose")
        if step is None:
            return
        last = self.view.step
        out = self.view.on_pose(step, x, y)
        if self.view.event is not None:
            self.count(self.view.event)
            if self.view.event in POSE_WARNINGS:
                self.get_logger().warning(
                    f"pose of step {step} after step {last}: {POSE_WARNINGS[self.view.event]}",
                    throttle_duration_sec=1.0,
                )
        if out is not None:
            pose, fraction = out
            self._log("pose", pose)
            self._log("time_fraction", fraction)

    def on_action(self, msg: itf.Vector3Stamped, _info=None) -> None:
        try:
            ax, ay = itf.read_action(msg)
        except itf.BadMessage as exc:
            return self.drop("action", str(exc))
        step = self._step(msg.header.stamp, "action")
        if step is not None:
            self._log("action", self.view.on_action(step, ax, ay))

    def on_lambda(self, msg: itf.StepValues, info) -> None:
        try:
            _, step, values = itf.read_lambda(msg, self.names, self.period_ns)
        except itf.BadMessage as exc:
            return self.drop("lambda", str(exc))
        self._log("lambda", self.view.on_lambda(step, values))

    def on_task_state(self, msg, _info=None) -> None:
        try:
            step, state = tm.read_state(self.task, msg, self.period_ns)
        except itf.BadMessage as exc:
            return self.drop("state", str(exc))
        self._log("state", self.view.on_state(step, state))

    def on_task_command(self, msg, _info=None) -> None:
        try:
            step, action = tm.read_action(self.task, msg, self.period_ns)
        except itf.BadMessage as exc:
            return self.drop("command", str(exc))
        if step is None:  # an unstamped Twist: the step of the latest state
            step = self.view.state_step or 0
        self._log("command", self.view.on_command(step, action))

    def on_task_rewards(self, msg, _info=None) -> None:
        try:
            _, step, values = itf.read_values(msg, self.names, "rewards", self.period_ns)
        except itf.BadMessage as exc:
            return self.drop("rewards", str(exc))
        out = self.view.on_rewards(step, values)
        if self.view.event is not None:
            self.count(self.view.event)
        if out is not None:
            self._log("requirements", out)

    def publish_scene(self) -> None:
        """The whole scene, while a client is subscribed (so a viewer that joins gets it)."""
        if self.scene.has_sinks():
            scene = self.view.scene()
            step = self.view.state_step if isinstance(self.view, TaskLiveView) else self.view.step
            if scene is not None:
                self.scene.log(scene, log_time=self.view.log_time(step or 0))

    def destroy_node(self) -> None:
        self.server.stop()
        self.reader.destroy_node()
        super().destroy_node()


def _never_called(_msg) -> None:  # the readers' node is not spun
    raise AssertionError("unreachable")


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(FoxgloveBridge, args))


if __name__ == "__main__":
    main()
