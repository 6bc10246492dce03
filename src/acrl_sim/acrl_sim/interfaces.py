"""The topic contract of the acrl graph: names, message types, QoS and (de)coding helpers.

Every node, the recorder, the player and the tests take topic names and QoS from here.

==========================  ==============================  ======================================
topic                       type                            content
==========================  ==============================  ======================================
``/acrl/pose``              geometry_msgs/PoseStamped       agent position s_t (x, y, z=0) in
                                                            frame ``map``; stamp = sim time of
                                                            step t (``t * step_period``)
``/acrl/constraint_rewards`` acrl_interfaces/StepValues    r_i(s_t), one per region, sent with
                                                            the pose of step t, carrying t
``/acrl/lambda``            acrl_interfaces/StepValues      lambda_0 and lambda_1 in answer to the
                                                            rewards of step 0, then lambda_{t+1}
                                                            to those of step t, carrying t + 1
``/acrl/action``            geometry_msgs/Vector3Stamped    unit direction a_t (z=0); stamp = the
                                                            stamp of the pose it answers
``/clock``                  rosgraph_msgs/Clock             sim time, one tick per step
``/diagnostics``            diagnostic_msgs/DiagnosticArray per-node counters of dropped input
``<step topic>/auth``       acrl_interfaces/StepAuth        the tag of each message of a step topic
                                                            of a standard type (pose, action,
                                                            /clock), sent just before it; a
                                                            StepValues carries its tag in its
                                                            ``tag`` (:mod:`acrl_sim.auth`)
``/acrl/policy_info``       std_msgs/String (latched)       the running policy's provenance, JSON:
                                                            ``acrl.policy_kind``,
                                                            ``acrl.policy_sha256``, ``acrl.task``
                                                            (the recorder writes it into the bag's
                                                            ``custom_data``)
==========================  ==============================  ======================================

The per-region values (``acrl_interfaces/msg/StepValues``, the package ``src/acrl_interfaces``)
carry the **run** and the **step** they belong to as integers, the task config's region names
in config order, one value per name, and ``header.stamp`` = the step's sim time. Bags written
before that package carried them as ``std_msgs/Float64MultiArray`` (``data = [run, step,
values]``, ``data_offset = 2``, or the values alone); :mod:`acrl_sim.bag` still reads those.
A task that names ``std_msgs/Float64MultiArray`` for its state or action keeps that layout
(:func:`make_array`, :func:`read_array`, used by :mod:`acrl_sim.task_messages`); a task with
no message of its own sends ``StepValues``.

Step alignment: every step message carries its step, and a node pairs by step, never by
count. Poses and actions carry it in their stamp (``step * step_period``), the values in
``step``. The run is a random identity the sim draws when it starts (``run``, below 2**53),
so a node tells a new run from an old one, e.g. after a restart; a pose of step 0 starts a
run too.
Readers of step topics keep every message (``STEP_READER_QOS``, keep-all): a flood of foreign
messages is read, counted and dropped, and can never push a real message out of a queue.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import NamedTuple

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Vector3Stamped
from nav_msgs.msg import Path
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from std_msgs.msg import ColorRGBA, Float64MultiArray, MultiArrayDimension, String
from visualization_msgs.msg import Marker, MarkerArray

from acrl_interfaces.msg import StepValues
from acrl_sim.topics import (  # noqa: F401 - the names the nodes use, from their one module
    ACTION_TOPIC,
    AGENT_MARKER_TOPIC,
    CLOCK_TOPIC,
    CONSTRAINT_REWARDS_TOPIC,
    DIAGNOSTICS_TOPIC,
    FRAME_ID,
    LAMBDA_TOPIC,
    PATH_TOPIC,
    POLICY_INFO_TOPIC,
    POSE_TOPIC,
    REGIONS_TOPIC,
    STEP_WRITER_HISTORY,
)
from acrl_sim.world import MIN_ACTION_NORM

#: Lock-step data: every message must arrive, in order. Transient-local on both sides: DDS
#: matches a writer and a reader on each side separately, and a volatile reader that matches
#: its writer a moment after the writer matched it silently misses what was sent in between
#: (seen here: a recorder that missed the first ~400 lambda messages). With transient-local
#: the late side is served from the writer's history. So start a graph as a whole: a node
#: restarted mid-run is served the last ``STEP_WRITER_HISTORY`` steps again.
#: Keep-all: a keep-last writer drops the oldest sample a reader has not acknowledged once
#: its depth is reached, and the reader never gets it (a recorder stopped for 12 s in a
#: 4,000-step run recorded 1,083 steps; in CI, a recorder behind a flood lost 2 /clock ticks).
#: A keep-all writer keeps them; a reader ``STEP_WRITER_HISTORY`` messages behind makes the
#: writer wait (:class:`acrl_sim.node_base.StepPublisher`). Nodes write through that class.
STEP_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: The readers of step topics: keep-all, so no message is overwritten in a reader's queue (a
#: flood waits in the writers' reliable resends instead). History is not part of QoS matching.
STEP_READER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: The sim's reader of actions: keep-all and volatile. A sim (re)started is never served the
#: answers to an earlier run's steps (actions carry no run); an action its writer sent before
#: matching is recovered by the lock-step re-send.
ACTION_READER_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_ALL,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
#: /clock: the step topics' QoS, for the same reasons (a recorder whose /clock reader matched
#: late missed every tick; in CI: a complete graph, and a recorder waiting for ticks that never
#: came). rclpy's time source reads it volatile, which a transient-local writer serves too.
CLOCK_QOS = STEP_QOS
DIAGNOSTICS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
#: latched: a viewer started later still gets the regions
LATCHED_QOS = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
VIZ_QOS = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)

#: Message types by topic, for the recorder and the player.
TOPIC_TYPES = {
    POSE_TOPIC: PoseStamped,
    CONSTRAINT_REWARDS_TOPIC: StepValues,
    LAMBDA_TOPIC: StepValues,
    ACTION_TOPIC: Vector3Stamped,
    CLOCK_TOPIC: Clock,
}


class BadMessage(ValueError):
    """A message that breaks the contract; the text says how (for a one-line log)."""


def step_stamp(step: int, step_period_ns: int) -> Time:
    """The sim-time stamp of step ``step``."""
    ns = step * step_period_ns
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def stamp_ns(stamp: Time) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def read_step(stamp: Time, step_period_ns: int) -> int:
    """The step a pose or action stamp names; :class:`BadMessage` unless it is a whole step
    >= 0 of ``step_period_ns``."""
    ns = stamp_ns(stamp)
    step, rest = divmod(ns, step_period_ns)
    if rest or step < 0:
        raise BadMessage(f"stamp {ns} ns is not a step of {step_period_ns} ns")
    return step


def region_label(names: Sequence[str]) -> str:
    return "region:" + ",".join(names)


#: elements of a step array before its values: the run and the step
ARRAY_HEADER = 2
#: run identities and steps are integers that float64 holds exactly
MAX_ID = 2**53


def make_array(
    values: Sequence[float], names: Sequence[str], run: int, step: int
) -> Float64MultiArray:
    """A labelled array of ``step`` of ``run``: the task graph's generic states and actions, and
    the per-region values as bags before ``acrl_interfaces`` carried them."""
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=region_label(names), size=len(names), stride=len(names))
    ]
    msg.layout.data_offset = ARRAY_HEADER
    msg.data = [float(run), float(step), *(float(v) for v in values)]
    return msg


class StepArray(NamedTuple):
    run: int
    step: int
    values: list[float]


def make_values(
    values: Sequence[float], names: Sequence[str], run: int, step: int, step_period_ns: int
) -> StepValues:
    """The per-region values (constraint rewards or lambda) of ``step`` of ``run``."""
    msg = StepValues(run=int(run), step=int(step), names=list(names))
    msg.values = [float(v) for v in values]
    msg.header.stamp = step_stamp(step, step_period_ns)
    return msg


def read_values(msg: StepValues, names: Sequence[str], what: str, step_period_ns: int) -> StepArray:
    """Run, step and values of per-region values; :class:`BadMessage` says what is wrong (other
    regions, a wrong count, a non-finite value, a stamp that is not the step's)."""
    if list(msg.names) != list(names):
        raise BadMessage(f"{what}: regions {list(msg.names)}, the task's are {list(names)}")
    values = [float(v) for v in msg.values]
    if len(values) != len(names):
        raise BadMessage(f"{what}: {len(values)} values for the {len(names)} regions")
    if not all(math.isfinite(v) for v in values):
        raise BadMessage(f"{what}: non-finite value in {values}")
    if msg.run >= MAX_ID:
        raise BadMessage(f"{what}: run {msg.run} is not below 2**53")
    if stamp_ns(msg.header.stamp) != msg.step * step_period_ns:
        raise BadMessage(
            f"{what}: stamp {stamp_ns(msg.header.stamp)} ns is not the sim time of step "
            f"{msg.step} ({step_period_ns} ns per step)"
        )
    return StepArray(int(msg.run), int(msg.step), values)


def read_lambda(msg: StepValues, names: Sequence[str], step_period_ns: int) -> StepArray:
    """Multipliers (:func:`read_values`), refused when one is negative."""
    arr = read_values(msg, names, "lambda", step_period_ns)
    if min(arr.values, default=0.0) < 0:
        raise BadMessage(f"lambda: negative multiplier in {arr.values} (step {arr.step})")
    return arr


def read_array(msg: Float64MultiArray, m: int, what: str) -> StepArray:
    """Run, step and values of an array (:func:`make_array`); :class:`BadMessage` says what is
    wrong (no run and step, a wrong count, a non-finite value)."""
    if msg.layout.data_offset != ARRAY_HEADER:
        raise BadMessage(
            f"{what}: data_offset {msg.layout.data_offset}, expected {ARRAY_HEADER} "
            "(run and step before the values)"
        )
    data = list(msg.data)
    if len(data) != ARRAY_HEADER + m:
        raise BadMessage(f"{what}: expected run, step and {m} values, got {len(data)} elements")
    if not all(math.isfinite(v) for v in data):
        raise BadMessage(f"{what}: non-finite value in {data}")
    run, step = data[0], data[1]
    for name, v in (("run", run), ("step", step)):
        if not (v == int(v) and 0 <= v < MAX_ID):
            raise BadMessage(f"{what}: {name} {v!r} is not an integer in 0..2**53")
    return StepArray(int(run), int(step), data[ARRAY_HEADER:])


def make_pose(x: float, y: float, stamp: Time) -> PoseStamped:
    msg = PoseStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME_ID
    msg.pose.position.x = float(x)
    msg.pose.position.y = float(y)
    msg.pose.orientation.w = 1.0
    return msg


def read_pose(msg: PoseStamped) -> tuple[float, float]:
    x, y = msg.pose.position.x, msg.pose.position.y
    if not (math.isfinite(x) and math.isfinite(y)):
        raise BadMessage(f"pose: non-finite position ({x}, {y})")
    return x, y


def make_action(ax: float, ay: float, stamp: Time) -> Vector3Stamped:
    msg = Vector3Stamped()
    msg.header.stamp = stamp
    msg.header.frame_id = FRAME_ID
    msg.vector.x = float(ax)
    msg.vector.y = float(ay)
    return msg


def read_action(msg: Vector3Stamped, min_norm: float = MIN_ACTION_NORM) -> tuple[float, float]:
    ax, ay = msg.vector.x, msg.vector.y
    if not (math.isfinite(ax) and math.isfinite(ay)):
        raise BadMessage(f"action: non-finite vector ({ax}, {ay})")
    if math.hypot(ax, ay) < min_norm:
        raise BadMessage(f"action: zero-length vector ({ax}, {ay})")
    return ax, ay


def provenance(kind: str, sha256: str, task: dict) -> dict[str, str]:
    """What a bag records of the policy that made it (its ``custom_data``)."""
    return {
        "acrl.policy_kind": kind,
        "acrl.policy_sha256": sha256,
        "acrl.task": json.dumps(task, sort_keys=True),
    }


def make_policy_info(info: dict[str, str]) -> String:
    return String(data=json.dumps(info, sort_keys=True))


def read_policy_info(msg: String) -> dict[str, str]:
    try:
        info = json.loads(msg.data)
    except json.JSONDecodeError as exc:
        raise BadMessage(f"policy info: not JSON ({exc})") from None
    keys = {"acrl.policy_kind", "acrl.policy_sha256", "acrl.task"}
    if not isinstance(info, dict) or set(info) != keys:
        raise BadMessage(f"policy info: expected the keys {sorted(keys)}")
    if not all(isinstance(v, str) for v in info.values()):
        raise BadMessage("policy info: values must be strings")
    return info


def make_clock(stamp: Time) -> Clock:
    return Clock(clock=stamp)


def make_diagnostics(node_name: str, counters: dict[str, int], stamp: Time) -> DiagnosticArray:
    """Counters of one node as a DiagnosticArray (level WARN once anything was dropped)."""
    status = DiagnosticStatus()
    status.name = node_name
    status.hardware_id = "acrl"
    dropped = sum(v for k, v in counters.items() if k.startswith("dropped"))
    status.level = DiagnosticStatus.WARN if dropped else DiagnosticStatus.OK
    status.message = f"{dropped} message(s) dropped" if dropped else "ok"
    status.values = [KeyValue(key=k, value=str(v)) for k, v in sorted(counters.items())]
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status]
    return msg


REGION_COLORS = [(0.85, 0.15, 0.15), (0.15, 0.35, 0.85), (0.2, 0.7, 0.2), (0.9, 0.6, 0.1)]


def make_region_markers(regions, size: float, stamp: Time) -> MarkerArray:
    """The square's outline and one translucent disc (cylinder) per region, ``ns`` "regions"."""
    out = MarkerArray()
    border = Marker()
    border.header.frame_id, border.header.stamp = FRAME_ID, stamp
    border.ns, border.id, border.type, border.action = "bounds", 0, Marker.LINE_STRIP, Marker.ADD
    border.pose.orientation.w = 1.0
    border.scale.x = 0.05
    border.color = ColorRGBA(r=0.5, g=0.5, b=0.5, a=1.0)
    for x, y in [(0, 0), (size, 0), (size, size), (0, size), (0, 0)]:
        pt = PoseStamped().pose.position
        pt.x, pt.y = float(x), float(y)
        border.points.append(pt)
    out.markers.append(border)
    for i, reg in enumerate(regions):
        m = Marker()
        m.header.frame_id, m.header.stamp = FRAME_ID, stamp
        m.ns, m.id, m.type, m.action = "regions", i, Marker.CYLINDER, Marker.ADD
        m.pose.position.x, m.pose.position.y = float(reg.center[0]), float(reg.center[1])
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = 2.0 * float(reg.radius)
        m.scale.z = 0.01
        r, g, b = REGION_COLORS[i % len(REGION_COLORS)]
        m.color = ColorRGBA(r=r, g=g, b=b, a=0.35)
        m.text = reg.name
        out.markers.append(m)
    return out


def make_agent_marker(x: float, y: float, stamp: Time) -> Marker:
    m = Marker()
    m.header.frame_id, m.header.stamp = FRAME_ID, stamp
    m.ns, m.id, m.type, m.action = "agent", 0, Marker.SPHERE, Marker.ADD
    m.pose.position.x, m.pose.position.y = float(x), float(y)
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 0.3
    m.color = ColorRGBA(r=0.1, g=0.1, b=0.1, a=1.0)
    return m


def make_path(poses: Sequence[PoseStamped], stamp: Time) -> Path:
    msg = Path()
    msg.header.frame_id, msg.header.stamp = FRAME_ID, stamp
    msg.poses = list(poses)
    return msg
