"""Recording a task graph into a rosbag2 bag, and reading it back without ROS.

:class:`TaskRecorder` subscribes (raw, in its own rclpy context) to the task's state and action
topics, the constraint rewards and lambda, keeps every message's serialized bytes as they came
over DDS, and writes them into an MCAP bag with rosbags, with the task and the policy in the
bag's ``custom_data``. :func:`read_task_bag` decodes a bag with rosbags alone (the typestore of
Jazzy's standard messages) into per-step arrays; a step missing or held twice is an error naming
it.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader, StoragePlugin, Writer

from acrl_sim import interfaces as itf
from acrl_sim import task_messages as tm
from acrl_sim.auth import load_authenticator, with_empty_tag
from acrl_sim.bag.schema import AUTHENTICATED_KEY, TYPESTORE  # Jazzy's and acrl_interfaces'
from acrl_sim.launch import loopback_here
from acrl_sim.monitor import spin_in_background, stop_in_background
from acrl_sim.node_base import StepSubscription
from acrl_sim.start_gate import StartGate
from acrl_sim.tasks.api import Task


class TaskBagError(ValueError):
    """A task bag that cannot be read as one run (the message says which step or topic)."""


@dataclass
class TaskRun:
    """One recorded run: ``states (T+1, d)``, ``actions (T, A)``, ``rewards (T, m)`` of the
    transitions, ``lambdas (T, m)`` in force at each step (lambda_0 = 0)."""

    states: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    lambdas: np.ndarray
    custom: dict[str, str]


class TaskRecorder:
    """Every step message of a task graph, in arrival order, serialized."""

    def __init__(
        self,
        task: Task,
        state_topic: str,
        action_topic: str,
        domain_id: int | None = None,
        key_file: str = "",
        authenticate: bool = True,
    ) -> None:
        """``key_file``: the graph's key (:mod:`acrl_sim.auth`; '': ``$ACRL_KEY_FILE``), used
        unless ``authenticate`` is off."""
        self.task = task
        self.topics = {
            state_topic: tm.state_type(task),
            action_topic: tm.action_type(task),
            itf.CONSTRAINT_REWARDS_TOPIC: "acrl_interfaces/StepValues",
            itf.LAMBDA_TOPIC: "acrl_interfaces/StepValues",
        }
        self.state_topic, self.action_topic = state_topic, action_topic
        self.messages: list[tuple[str, bytes, int]] = []  # topic, bytes, arrival ns
        self.lock = threading.Lock()
        self.context = Context()
        loopback_here()  # the graph's own DDS settings, in this process too
        rclpy.init(context=self.context, **({} if domain_id is None else {"domain_id": domain_id}))
        self.node = Node("acrl_task_recorder", context=self.context)
        #: messages refused: unauthenticated or with a tag that authenticates nothing
        self.rejected: dict[str, int] = {}
        auth = load_authenticator(key_file, authenticate)
        self.authenticated = auth is not None
        self.subscriptions = {
            topic: StepSubscription(
                self.node,
                auth,
                tm.message_type(kind),
                topic,
                lambda raw, t=topic: self._on(t, raw),
                itf.STEP_READER_QOS,
                raw=True,
                on_drop=self._reject,
            )
            for topic, kind in self.topics.items()
        }
        #: a follower of the run (:mod:`acrl_sim.start_gate`): ready once its readers hear
        self.gate = StartGate(self.node, self.subscriptions)
        #: every node's latest /diagnostics counters (not written to the bag)
        self.diagnostics: dict[str, dict[str, int]] = {}
        self.node.create_subscription(
            itf.DiagnosticArray, itf.DIAGNOSTICS_TOPIC, self._on_diagnostics, itf.DIAGNOSTICS_QOS
        )
        self.executor, self._thread = spin_in_background(self.context, self.node)

    def _reject(self, key: str, _reason: str) -> None:
        self.rejected[key] = self.rejected.get(key, 0) + 1

    def _on(self, topic: str, raw: bytes) -> None:
        with self.lock:
            self.messages.append((topic, bytes(raw), time.time_ns()))

    def _on_diagnostics(self, msg) -> None:
        with self.lock:
            for st in msg.status:
                counters = {}
                for kv in st.values:
                    try:
                        counters[kv.key] = int(kv.value)
                    except ValueError:
                        continue
                self.diagnostics[st.name] = counters

    def count(self, topic: str) -> int:
        with self.lock:
            return sum(1 for t, _, _ in self.messages if t == topic)

    def decoded(self, topic: str) -> list:
        kind = tm.message_type(self.topics[topic])
        with self.lock:
            raws = [r for t, r, _ in self.messages if t == topic]
        return [deserialize_message(r, kind) for r in raws]

    def write_bag(self, path: str | Path, custom: dict[str, str]) -> Path:
        """The recorded messages, as received, into an MCAP bag at ``path`` (a new folder);
        a StepValues with its tag emptied (a bag holds no tags, so it is the same under any
        key)."""
        writer = Writer(Path(path), version=9, storage_plugin=StoragePlugin.MCAP)
        custom = {AUTHENTICATED_KEY: "true" if self.authenticated else "false", **custom}
        for key, value in custom.items():
            writer.set_custom_data(key, value)
        with writer:
            conns = {
                t: writer.add_connection(t, k.replace("/", "/msg/"), typestore=TYPESTORE)
                for t, k in self.topics.items()
            }
            with self.lock:
                msgs = list(self.messages)
            values = {t for t, k in self.topics.items() if k == tm.GENERIC}
            for topic, raw, ns in msgs:
                if topic in values:
                    raw = with_empty_tag(raw) or raw  # else as received: its read names it
                writer.write(conns[topic], ns, raw)
        return Path(path)

    def close(self) -> None:
        stop_in_background(self.context, self.node, self.executor, self._thread)
        for sub in self.subscriptions.values():  # count what never authenticated
            sub.flush()


def _by_step(items: list[tuple[int, np.ndarray]], first: int, n: int, what: str) -> np.ndarray:
    held: dict[int, np.ndarray] = {}
    for step, v in items:
        if step in held and not np.array_equal(held[step], v):
            raise TaskBagError(f"{what}: step {step} held twice with different values")
        held.setdefault(step, v)
    missing = [s for s in range(first, first + n) if s not in held]
    if missing:
        raise TaskBagError(f"{what}: step {missing[0]} missing ({len(missing)} missing)")
    return np.stack([held[s] for s in range(first, first + n)])


def read_task_bag(path: str | Path, task: Task, steps: int | None = None) -> TaskRun:
    """A recorded run of ``steps`` steps (None: as many as it has rewards for) from a bag,
    decoded by rosbags (no ROS runtime)."""
    period = round(task.step_period * 1e9)
    got: dict[str, list] = {"state": [], "action": [], "rewards": [], "lambda": []}
    with Reader(Path(path)) as plain:
        custom = dict(plain.storage.metadata.custom or {})  # metadata.yaml custom_data
    runs: set[int] = set()
    kinds = {tuple(task.action_names): "action", tuple(task.state_names): "state"}
    with AnyReader([Path(path)], default_typestore=TYPESTORE) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            values_of = conn.msgtype == "acrl_interfaces/msg/StepValues"
            if values_of and conn.topic not in (itf.CONSTRAINT_REWARDS_TOPIC, itf.LAMBDA_TOPIC):
                key = kinds.get(tuple(msg.names))  # a generic state or action, by its names
                if key is None:
                    raise TaskBagError(
                        f"{path}: {conn.topic} carries values named {list(msg.names)}, neither "
                        f"the task's state {task.state_names} nor its action {task.action_names}"
                    )
                got[key].append((int(msg.step), np.asarray(msg.values, dtype=np.float64)))
            elif conn.topic == itf.CONSTRAINT_REWARDS_TOPIC or conn.topic == itf.LAMBDA_TOPIC:
                if values_of:
                    run, step, values = int(msg.run), int(msg.step), msg.values
                else:  # std_msgs/Float64MultiArray [run, step, values], bags before the type
                    run, step, values = int(msg.data[0]), int(msg.data[1]), msg.data[2:]
                runs.add(run)
                key = "rewards" if conn.topic == itf.CONSTRAINT_REWARDS_TOPIC else "lambda"
                got[key].append((step, np.asarray(values, dtype=np.float64)))
            elif conn.msgtype == "nav_msgs/msg/Odometry":
                p, q = msg.pose.pose.position, msg.pose.pose.orientation
                step = (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) // period
                th = 2.0 * np.arctan2(q.z, q.w)
                got["state"].append(
                    (step, np.array([p.x, p.y, np.arctan2(np.sin(th), np.cos(th))]))
                )
            elif conn.msgtype == "geometry_msgs/msg/TwistStamped":
                step = (msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec) // period
                got["action"].append((step, np.array([msg.twist.linear.x, msg.twist.angular.z])))
            elif conn.msgtype == "std_msgs/msg/Float64MultiArray":
                key = "state" if msg.layout.dim[0].label.startswith("state:") else "action"
                got[key].append((int(msg.data[1]), np.asarray(msg.data[2:], dtype=np.float64)))
    if len(runs) > 1:
        raise TaskBagError(f"{path}: rewards and lambda of {len(runs)} runs ({sorted(runs)})")
    m = task.num_constraints
    if steps is None:
        steps = 1 + max((t for t, _ in got["rewards"]), default=-1)
    lambdas = _by_step(got["lambda"] + [(0, np.zeros(m))], 0, steps, "lambda")
    return TaskRun(
        _by_step(got["state"], 0, steps + 1, "state"),
        _by_step(got["action"], 0, steps, "action"),
        _by_step(got["rewards"], 0, steps, "rewards"),
        lambdas,
        {str(k): str(v) for k, v in custom.items()},
    )


def provenance(task: Task, kind: str, sha256: str) -> dict[str, str]:
    return {
        "acrl.task": json.dumps(task.to_dict(), sort_keys=True),
        "acrl.policy_kind": kind,
        "acrl.policy_sha256": sha256,
    }
