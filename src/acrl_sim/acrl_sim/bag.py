"""The bag schema of acrl, and writing and reading it with ``rosbags`` (no rclpy needed).

A bag is a standard rosbag2 folder (``metadata.yaml`` + MCAP by default, sqlite3 as an option)
holding the graph's topics as they are on the wire (CDR, the Jazzy message definitions stored):

===========================  ============================  =================================
topic                        type                          one message per step t
===========================  ============================  =================================
``/acrl/constraint_rewards`` std_msgs/msg/Float64MultiArray r(s_t)
``/acrl/pose``               geometry_msgs/msg/PoseStamped s_t, stamp = t * step_period
``/clock``                   rosgraph_msgs/msg/Clock       t * step_period
``/acrl/lambda``             std_msgs/msg/Float64MultiArray lambda in force at step t
``/acrl/action``             geometry_msgs/msg/Vector3Stamped a_t (unit), stamp = the pose's
===========================  ============================  =================================

Steps are counted over the whole bag: the k-th message of a topic belongs to global step k (the
lock-step contract). Its log time is ``k * step_period + rank`` nanoseconds, rank 0..4 in the
order above, so log time is sim time and a reader sorts a step's messages in publish order.
**Runs** (episodes) are delimited by the pose stamp: a run starts where a pose is stamped at
step 0. A transition (s, lambda, a, r, s') is read back as step k's pose, lambda, action and
rewards, and the next step's pose in the same run (the last step of a run has ``done=True``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

REWARDS_TOPIC = "/acrl/constraint_rewards"
POSE_TOPIC = "/acrl/pose"
CLOCK_TOPIC = "/clock"
LAMBDA_TOPIC = "/acrl/lambda"
ACTION_TOPIC = "/acrl/action"

#: topic -> (message type, rank of its log time within a step)
SCHEMA: dict[str, tuple[str, int]] = {
    REWARDS_TOPIC: ("std_msgs/msg/Float64MultiArray", 0),
    POSE_TOPIC: ("geometry_msgs/msg/PoseStamped", 1),
    CLOCK_TOPIC: ("rosgraph_msgs/msg/Clock", 2),
    LAMBDA_TOPIC: ("std_msgs/msg/Float64MultiArray", 3),
    ACTION_TOPIC: ("geometry_msgs/msg/Vector3Stamped", 4),
}
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
DEFAULT_STEP_PERIOD_NS = 100_000_000

_INF = QosTime(0x7FFFFFFF, 0xFFFFFFFF)
#: the offered QoS stored with each connection (mirrors interfaces.STEP_QOS / CLOCK_QOS)
STEP_QOS = Qos(
    QosHistory.KEEP_LAST,
    1000,
    QosReliability.RELIABLE,
    QosDurability.VOLATILE,
    _INF,
    _INF,
    QosLiveliness.AUTOMATIC,
    _INF,
    False,
)
CLOCK_QOS = Qos(
    QosHistory.KEEP_LAST,
    1,
    QosReliability.RELIABLE,
    QosDurability.VOLATILE,
    _INF,
    _INF,
    QosLiveliness.AUTOMATIC,
    _INF,
    False,
)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagError(ValueError):
    """A bag that cannot be read as an acrl bag; the message names the bag and the problem."""


def log_time(global_step: int, topic: str, step_period_ns: int = DEFAULT_STEP_PERIOD_NS) -> int:
    return global_step * step_period_ns + SCHEMA[topic][1]


def stamp_step(raw: bytes | memoryview, step_period_ns: int = DEFAULT_STEP_PERIOD_NS) -> int:
    """The step of a stamped message (PoseStamped, Vector3Stamped, Clock) from its raw CDR."""
    sec, nanosec = struct.unpack_from("<iI", raw, 4)  # after the 4-byte encapsulation header
    return round((sec * 1_000_000_000 + nanosec) / step_period_ns)


class BagWriter:
    """Open a bag folder with every schema topic, write raw CDR messages by global step."""

    def __init__(
        self, path: str | Path, storage: str = "mcap", step_period_ns: int = DEFAULT_STEP_PERIOD_NS
    ) -> None:
        if storage not in STORAGES:
            raise BagError(f"{path}: storage {storage!r} is not one of {sorted(STORAGES)}")
        self.path = Path(path)
        self.step_period_ns = step_period_ns
        self.writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        self.writer.open()
        self.connections = {
            topic: self.writer.add_connection(
                topic,
                msgtype,
                typestore=TYPESTORE,
                offered_qos_profiles=[CLOCK_QOS if topic == CLOCK_TOPIC else STEP_QOS],
            )
            for topic, (msgtype, _) in SCHEMA.items()
        }
        self.count = 0

    def write(self, topic: str, global_step: int, raw: bytes | memoryview) -> None:
        self.writer.write(
            self.connections[topic], log_time(global_step, topic, self.step_period_ns), raw
        )
        self.count += 1

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *_) -> None:
        self.close()


@dataclass
class Transitions:
    """A bag as arrays, one row per step: ``states (N, 2)``, ``lambdas (N, m)``,
    ``actions (N, 2)``, ``rewards (N, m)``, ``next_states (N, 2)``, ``run (N,)``,
    ``step (N,)`` (step within its run) and ``done (N,)`` (last step of its run: no s')."""

    states: np.ndarray
    lambdas: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_states: np.ndarray
    run: np.ndarray
    step: np.ndarray
    done: np.ndarray
    region_labels: list[str]

    def __len__(self) -> int:
        return len(self.states)


def _region_names(label: str) -> list[str]:
    return label.split(":", 1)[1].split(",") if label.startswith("region:") else []


def read_bag(
    path: str | Path, num_regions: int | None = None, step_period_ns: int = DEFAULT_STEP_PERIOD_NS
) -> Transitions:
    """Decode an acrl bag into :class:`Transitions`; :class:`BagError` names what is wrong."""
    p = Path(path)
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
        raise BagError(f"{p}: not a readable rosbag2 folder ({exc})") from None
    try:
        topics = {c.topic: c for c in reader.connections}
        needed = [POSE_TOPIC, REWARDS_TOPIC, LAMBDA_TOPIC, ACTION_TOPIC]
        missing = [t for t in needed if t not in topics]
        if missing:
            raise BagError(f"{p}: missing topic(s) {', '.join(missing)}")
        for t in needed:
            if topics[t].msgtype != SCHEMA[t][0]:
                raise BagError(f"{p}: {t} has type {topics[t].msgtype}, expected {SCHEMA[t][0]}")
        counts = {t: topics[t].msgcount for t in needed}
        n = counts[POSE_TOPIC]
        if n == 0:
            raise BagError(f"{p}: no poses")
        if len(set(counts.values())) != 1:
            raise BagError(f"{p}: steps are incomplete, messages per topic {counts}")
        m = num_regions
        states = np.empty((n, 2))
        actions = np.empty((n, 2))
        pose_steps = np.empty(n, dtype=np.int64)
        arrays: dict[str, np.ndarray] = {}
        labels: list[str] = []
        seen = dict.fromkeys(needed, 0)
        conns = [topics[t] for t in needed]
        for conn, t_log, raw in reader.messages(connections=conns):
            topic = conn.topic
            k = (t_log - SCHEMA[topic][1]) // step_period_ns
            if k != seen[topic]:
                raise BagError(f"{p}: {topic} message {seen[topic]} is logged at step {k}")
            seen[topic] += 1
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            if topic == POSE_TOPIC:
                states[k] = (msg.pose.position.x, msg.pose.position.y)
                st = msg.header.stamp
                pose_steps[k] = round((st.sec * 1_000_000_000 + st.nanosec) / step_period_ns)
            elif topic == ACTION_TOPIC:
                actions[k] = (msg.vector.x, msg.vector.y)
            else:
                data = np.asarray(msg.data, dtype=np.float64)
                if m is None:
                    m = len(data)
                if len(data) != m:
                    raise BagError(
                        f"{p}: {topic} step {k} has {len(data)} values, the config has {m} regions"
                    )
                if topic not in arrays:
                    arrays[topic] = np.empty((n, m))
                    if msg.layout.dim:
                        labels = _region_names(msg.layout.dim[0].label)
                arrays[topic][k] = data
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - a truncated or corrupt storage file
        raise BagError(f"{p}: corrupt bag ({exc.__class__.__name__}: {exc})") from None
    finally:
        reader.close()
    run_start = pose_steps == 0
    if not run_start[0]:
        raise BagError(f"{p}: the first pose is not a run start (stamp step {pose_steps[0]})")
    run = np.cumsum(run_start) - 1
    step_in_run = np.arange(n) - np.flatnonzero(run_start)[run]
    if not np.array_equal(step_in_run, pose_steps):
        raise BagError(f"{p}: pose stamps are not consecutive within runs")
    done = np.ones(n, dtype=bool)
    done[:-1] = run[1:] != run[:-1]
    next_states = np.where(done[:, None], np.nan, np.roll(states, -1, axis=0))
    return Transitions(
        states,
        arrays[LAMBDA_TOPIC],
        actions,
        arrays[REWARDS_TOPIC],
        next_states,
        run,
        step_in_run,
        done,
        labels,
    )


def _template(msgtype: str, fill) -> tuple[bytes, dict[str, int]]:
    """Serialise a message with sentinel values; return it and the byte offset of each field."""
    sentinels = {}
    msg = fill(sentinels)
    raw = bytes(TYPESTORE.serialize_cdr(msg, msgtype))
    offsets = {}
    for name, (value, fmt) in sentinels.items():
        at = raw.find(struct.pack(fmt, value))
        if at < 0 or raw.find(struct.pack(fmt, value), at + 1) >= 0:
            raise AssertionError(f"template field {name} of {msgtype} not unique")
        offsets[name] = at
    return raw, offsets


class StepEncoder:
    """Vectorised CDR encoding of a batch of steps: one template per topic, fields patched in
    with numpy, so generating millions of messages needs no per-message Python objects."""

    def __init__(self, region_names: list[str], frame_id: str = "map") -> None:
        t = TYPESTORE.types
        Time, Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        label = "region:" + ",".join(region_names)
        m = len(region_names)
        self.m = m

        def header(s):
            s["sec"], s["nanosec"] = (1_234_567, "<i"), (987_654_321, "<I")
            return Header(stamp=Time(sec=1_234_567, nanosec=987_654_321), frame_id=frame_id)

        def pose(s):
            h = header(s)
            s["x"], s["y"] = (1234.5, "<d"), (-4321.25, "<d")
            g = t["geometry_msgs/msg/Pose"]
            return t["geometry_msgs/msg/PoseStamped"](
                header=h,
                pose=g(
                    position=t["geometry_msgs/msg/Point"](x=1234.5, y=-4321.25, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
            )

        def action(s):
            h = header(s)
            s["x"], s["y"] = (1234.5, "<d"), (-4321.25, "<d")
            return t["geometry_msgs/msg/Vector3Stamped"](
                header=h, vector=t["geometry_msgs/msg/Vector3"](x=1234.5, y=-4321.25, z=0.0)
            )

        def clock(s):
            s["sec"], s["nanosec"] = (1_234_567, "<i"), (987_654_321, "<I")
            return t["rosgraph_msgs/msg/Clock"](clock=Time(sec=1_234_567, nanosec=987_654_321))

        def array(s):
            values = [1000.5 + 17.25 * i for i in range(m)]
            for i, v in enumerate(values):
                s[f"v{i}"] = (v, "<d")
            dim = t["std_msgs/msg/MultiArrayDimension"](label=label, size=m, stride=m)
            layout = t["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=0)
            return t["std_msgs/msg/Float64MultiArray"](
                layout=layout, data=np.array(values, dtype=np.float64)
            )

        self.templates = {
            POSE_TOPIC: _template(SCHEMA[POSE_TOPIC][0], pose),
            ACTION_TOPIC: _template(SCHEMA[ACTION_TOPIC][0], action),
            CLOCK_TOPIC: _template(SCHEMA[CLOCK_TOPIC][0], clock),
            REWARDS_TOPIC: _template(SCHEMA[REWARDS_TOPIC][0], array),
            LAMBDA_TOPIC: _template(SCHEMA[LAMBDA_TOPIC][0], array),
        }

    def _batch(self, topic: str, n: int) -> tuple[np.ndarray, dict[str, int]]:
        raw, offsets = self.templates[topic]
        return np.tile(np.frombuffer(raw, dtype=np.uint8), (n, 1)), offsets

    @staticmethod
    def _put(buf: np.ndarray, at: int, values: np.ndarray, dtype: str) -> None:
        v = np.ascontiguousarray(values, dtype=dtype)
        buf[:, at : at + v.itemsize] = v.view(np.uint8).reshape(len(v), v.itemsize)

    def encode(
        self,
        steps_in_run: np.ndarray,
        states: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        lambdas: np.ndarray,
        step_period_ns: int = DEFAULT_STEP_PERIOD_NS,
    ) -> dict[str, np.ndarray]:
        """``(n, size)`` uint8 arrays of serialised messages per topic for n steps."""
        n = len(steps_in_run)
        ns = np.asarray(steps_in_run, dtype=np.int64) * step_period_ns
        sec, nsec = (ns // 1_000_000_000).astype("<i4"), (ns % 1_000_000_000).astype("<u4")
        out = {}
        for topic in (POSE_TOPIC, ACTION_TOPIC, CLOCK_TOPIC):
            buf, off = self._batch(topic, n)
            self._put(buf, off["sec"], sec, "<i4")
            self._put(buf, off["nanosec"], nsec, "<u4")
            if topic != CLOCK_TOPIC:
                xy = states if topic == POSE_TOPIC else actions
                self._put(buf, off["x"], xy[:, 0], "<f8")
                self._put(buf, off["y"], xy[:, 1], "<f8")
            out[topic] = buf
        for topic, values in ((REWARDS_TOPIC, rewards), (LAMBDA_TOPIC, lambdas)):
            buf, off = self._batch(topic, n)
            for i in range(self.m):
                self._put(buf, off[f"v{i}"], values[:, i], "<f8")
            out[topic] = buf
        return out
