"""The bag schema: the topics, their types and log-time ranks, the QoS stored with each
connection, the storages, and the helpers every part of :mod:`acrl_sim.bag` shares."""

from __future__ import annotations

import json
import struct
from functools import lru_cache
from pathlib import Path

from rosbags.interfaces import (
    MessageDefinitionFormat,
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from acrl_sim.topics import (
    ACTION_TOPIC,
    CLOCK_TOPIC,
    LAMBDA_TOPIC,
    POSE_TOPIC,
)
from acrl_sim.topics import CONSTRAINT_REWARDS_TOPIC as REWARDS_TOPIC

#: the per-region values of a step (package ``acrl_interfaces``)
VALUES_TYPE = "acrl_interfaces/msg/StepValues"
#: what bags before ``acrl_interfaces`` hold on the rewards and lambda topics (still read)
LEGACY_ARRAY_TYPE = "std_msgs/msg/Float64MultiArray"
#: topic -> (message type, rank of its log time within a step)
SCHEMA: dict[str, tuple[str, int]] = {
    REWARDS_TOPIC: (VALUES_TYPE, 0),
    POSE_TOPIC: ("geometry_msgs/msg/PoseStamped", 1),
    CLOCK_TOPIC: ("rosgraph_msgs/msg/Clock", 2),
    LAMBDA_TOPIC: (VALUES_TYPE, 3),
    ACTION_TOPIC: ("geometry_msgs/msg/Vector3Stamped", 4),
}
STORAGES = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}
DEFAULT_STEP_PERIOD_NS = 100_000_000

_INF = QosTime(0x7FFFFFFF, 0xFFFFFFFF)


def _reliable_keep_all(durability: QosDurability) -> Qos:
    return Qos(
        QosHistory.KEEP_ALL,
        0,
        QosReliability.RELIABLE,
        durability,
        _INF,
        _INF,
        QosLiveliness.AUTOMATIC,
        _INF,
        False,
    )


#: the offered QoS stored with each connection: interfaces.STEP_QOS, which /clock shares
STEP_QOS = _reliable_keep_all(QosDurability.TRANSIENT_LOCAL)


def _acrl_types() -> dict:
    """The definitions of ``acrl_interfaces``, from the ``.msg`` files the package installs
    (found through ``AMENT_PREFIX_PATH``, as ROS 2 finds them): rosbags then writes and reads
    them with no ROS runtime, and every MCAP bag stores them."""
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory

    try:
        share = Path(get_package_share_directory("acrl_interfaces"))
    except PackageNotFoundError:
        raise ImportError(
            "acrl_interfaces is not installed: build it (colcon build) and source "
            "install/setup.bash"
        ) from None
    name = VALUES_TYPE.rsplit("/", 1)[-1]
    return get_types_from_msg((share / "msg" / f"{name}.msg").read_text(), VALUES_TYPE)


TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
TYPESTORE.register(_acrl_types())
#: the CDR of an empty ``uint8[]``: the tag field of a StepValues in a bag
EMPTY_TAG = b"\x00\x00\x00\x00"


def untagged_values(conn) -> bool:
    """Whether a bag's connection holds StepValues as defined before the type carried its
    ``tag`` (the definition the bag stores says so; a bag that stores none holds ours)."""
    if conn.msgtype != VALUES_TYPE or conn.msgdef.format != MessageDefinitionFormat.MSG:
        return False
    return not _has_tag(conn.msgdef.data)


@lru_cache(maxsize=8)
def _has_tag(definition: str) -> bool:
    fields = get_types_from_msg(definition, VALUES_TYPE)[VALUES_TYPE][1]
    return any(name == "tag" for name, _ in fields)


@lru_cache(maxsize=1)
def untagged_typestore():
    """Jazzy's types and StepValues without its tag field (its last): the definitions of bags
    written before the field (to read them, and to write one in a test)."""
    store = get_typestore(Stores.ROS2_JAZZY)
    fields = TYPESTORE.fielddefs[VALUES_TYPE]
    store.register({VALUES_TYPE: (fields[0], [f for f in fields[1] if f[0] != "tag"])})
    return store


def typestore_of(connections) -> object:
    """The typestore that decodes a bag's step messages: :data:`TYPESTORE`, or for a bag
    written before StepValues carried its tag, one with the type as that bag defines it."""
    return untagged_typestore() if any(untagged_values(c) for c in connections) else TYPESTORE


def with_tag_field(raw: bytes | memoryview) -> bytes:
    """A StepValues of an older bag as the type is now: its tag, the last field, empty."""
    return bytes(raw) + EMPTY_TAG


class BagError(ValueError):
    """A bag that cannot be read as an acrl bag; the message names the bag and the problem."""


def log_time(global_step: int, topic: str, step_period_ns: int = DEFAULT_STEP_PERIOD_NS) -> int:
    return global_step * step_period_ns + SCHEMA[topic][1]


def stamp_step(raw: bytes | memoryview, step_period_ns: int = DEFAULT_STEP_PERIOD_NS) -> int:
    """The step of a stamped message (PoseStamped, Vector3Stamped, Clock) from its raw CDR."""
    sec, nanosec = struct.unpack_from("<iI", raw, 4)  # after the 4-byte encapsulation header
    return round((sec * 1_000_000_000 + nanosec) / step_period_ns)


PROVENANCE_SIDECAR = "acrl_provenance.json"
#: custom_data: "true" when the recorder took only messages authenticated with the graph's key
#: (:mod:`acrl_sim.auth`), "false" when the graph ran with authentication off
AUTHENTICATED_KEY = "acrl.authenticated"


def write_provenance_sidecar(folder: str | Path, info: dict[str, str]) -> None:
    """``folder/acrl_provenance.json`` (atomically): the bag's provenance before its
    ``metadata.yaml`` exists. rosbag2 tools ignore files the metadata does not list."""
    path = Path(folder) / PROVENANCE_SIDECAR
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(info, sort_keys=True) + "\n")
    tmp.replace(path)


STEP_TOPICS = [POSE_TOPIC, REWARDS_TOPIC, LAMBDA_TOPIC, ACTION_TOPIC]


def region_names(label: str) -> list[str]:
    return label.split(":", 1)[1].split(",") if label.startswith("region:") else []
