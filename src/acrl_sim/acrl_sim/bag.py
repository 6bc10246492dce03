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

Poses and actions: the k-th message of the topic, in log-time order, belongs to global step k
(the lock-step contract), and the k-th action carries the stamp of the k-th pose. The arrays
carry their run and step (``data = [run, step, values]``, see :mod:`acrl_sim.interfaces`) and
are placed by them: the i-th run identity to appear is the bag's i-th run, a re-sent copy is
read once, and a copy with other values, a step outside its run or a step without its message
fails the read naming the topic and the step (bags written before the arrays carried steps,
``data_offset = 0``, are placed by rank). The reader takes the steps from that alone, so a bag
of ``ros2 bag record`` (wall-clock receive times, a step's messages in any order, extra
topics, other QoS) reads like one of ours. Ours
log at ``k * step_period + rank`` nanoseconds, rank 0..4 in the order above, so log time is sim
time. **Runs** (episodes) are delimited by the pose stamp: a run starts where a pose is stamped
at step 0. Every MCAP chunk written here carries the CRC-32 of its records (rosbags leaves 0),
and a chunk that fails it fails the read. A transition (s, lambda, a, r, s') is read back as
step k's pose, lambda, action and rewards, and the next step's pose in the same run (the last
step of a run has ``done=True``).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from isal.isal_zlib import crc32  # the CRC-32 of zlib, 5x faster here (ISA-L)
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.storage_mcap import McapWriter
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


def _reliable(depth: int, durability: QosDurability) -> Qos:
    return Qos(
        QosHistory.KEEP_LAST,
        depth,
        QosReliability.RELIABLE,
        durability,
        _INF,
        _INF,
        QosLiveliness.AUTOMATIC,
        _INF,
        False,
    )


#: the offered QoS stored with each connection: interfaces.STEP_QOS, which /clock shares
STEP_QOS = _reliable(1000, QosDurability.TRANSIENT_LOCAL)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


class BagError(ValueError):
    """A bag that cannot be read as an acrl bag; the message names the bag and the problem."""


def log_time(global_step: int, topic: str, step_period_ns: int = DEFAULT_STEP_PERIOD_NS) -> int:
    return global_step * step_period_ns + SCHEMA[topic][1]


def stamp_step(raw: bytes | memoryview, step_period_ns: int = DEFAULT_STEP_PERIOD_NS) -> int:
    """The step of a stamped message (PoseStamped, Vector3Stamped, Clock) from its raw CDR."""
    sec, nanosec = struct.unpack_from("<iI", raw, 4)  # after the 4-byte encapsulation header
    return round((sec * 1_000_000_000 + nanosec) / step_period_ns)


PROVENANCE_SIDECAR = "acrl_provenance.json"


def write_provenance_sidecar(folder: str | Path, info: dict[str, str]) -> None:
    """``folder/acrl_provenance.json`` (atomically): the bag's provenance before its
    ``metadata.yaml`` exists. rosbag2 tools ignore files the metadata does not list."""
    path = Path(folder) / PROVENANCE_SIDECAR
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(info, sort_keys=True) + "\n")
    tmp.replace(path)


class BagWriter:
    """Open a bag folder with every schema topic, write raw CDR messages by global step."""

    def __init__(
        self,
        path: str | Path,
        storage: str = "mcap",
        step_period_ns: int = DEFAULT_STEP_PERIOD_NS,
        custom_data: dict[str, str] | None = None,
    ) -> None:
        if storage not in STORAGES:
            raise BagError(f"{path}: storage {storage!r} is not one of {sorted(STORAGES)}")
        self.path = Path(path)
        self.step_period_ns = step_period_ns
        self.writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        for key, value in (custom_data or {}).items():  # metadata.yaml custom_data (provenance)
            self.writer.set_custom_data(key, value)
        self.writer.open()
        if isinstance(getattr(self.writer, "storage", None), McapWriter):
            _write_chunk_crcs(self.writer.storage)
        self.connections = {
            topic: self.writer.add_connection(
                topic,
                msgtype,
                typestore=TYPESTORE,
                offered_qos_profiles=[STEP_QOS],
            )
            for topic, (msgtype, _) in SCHEMA.items()
        }
        self.count = 0

    def write(self, topic: str, global_step: int, raw: bytes | memoryview) -> None:
        self.writer.write(
            self.connections[topic], log_time(global_step, topic, self.step_period_ns), raw
        )
        self.count += 1

    def write_steps(self, msgs: dict[str, np.ndarray], first_step: int) -> None:
        """Write n whole steps at once: ``msgs[topic]`` is ``(n, size)`` serialised messages
        (from :class:`StepEncoder`) for global steps ``first_step ..``.

        For MCAP the message records of about 1 MiB of steps are built in one numpy array and
        handed to rosbags' MCAP writer as one chunk (its own chunk, index and statistics code
        does the rest). This uses rosbags internals (pinned in requirements.txt); other
        storages take the one-message-at-a-time path."""
        order = [t for t, _ in sorted(SCHEMA.items(), key=lambda kv: kv[1][1])]
        n = len(msgs[order[0]])
        storage = getattr(self.writer, "storage", None)
        if not isinstance(storage, McapWriter) or self.writer.compression_mode.name != "NONE":
            for i in range(n):
                for topic in order:
                    self.write(topic, first_step + i, msgs[topic][i].data)
            return
        sizes = [31 + msgs[t].shape[1] for t in order]
        step_bytes = sum(sizes)
        per_chunk = max(1, 2**20 // step_bytes)
        for s0 in range(0, n, per_chunk):
            k = min(per_chunk, n - s0)
            g = first_step + s0 + np.arange(k, dtype=np.int64)
            block = np.empty((k, step_bytes), dtype=np.uint8)
            base = storage.chunk.bio.tell()
            col = 0
            for topic, size in zip(order, sizes, strict=True):
                conn = self.connections[topic]
                ts = (g * self.step_period_ns + SCHEMA[topic][1]).astype("<u8")
                head = np.zeros(
                    k,
                    dtype=[
                        ("op", "u1"),
                        ("len", "<u8"),
                        ("ch", "<u2"),
                        ("seq", "<u4"),
                        ("log", "<u8"),
                        ("pub", "<u8"),
                    ],
                )
                head["op"], head["len"], head["ch"] = 0x05, size - 9, conn.id
                head["log"], head["pub"] = ts, ts
                block[:, col : col + 31] = head.view(np.uint8).reshape(k, 31)
                block[:, col + 31 : col + size] = msgs[topic][s0 : s0 + k]
                offsets = base + np.arange(k, dtype=np.int64) * step_bytes + col
                storage.chunk.msgs[conn.id].extend(zip(ts.tolist(), offsets.tolist(), strict=True))
                storage.channel_stats[conn.id] += k
                self.writer.counts[conn.id] += k
                col += size
            storage.chunk.bio.write(block.tobytes())
            t_min = int(g[0]) * self.step_period_ns
            t_max = int(g[-1]) * self.step_period_ns + max(r for _, r in SCHEMA.values())
            for obj in (storage, storage.chunk):
                obj.message_start_time = min(obj.message_start_time, t_min)
                obj.message_end_time = max(obj.message_end_time, t_max)
            self.writer.min_timestamp = min(self.writer.min_timestamp, t_min)
            self.writer.max_timestamp = max(self.writer.max_timestamp, t_max)
            storage.close_chunk()
            self.count += k * len(order)

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``metadata.yaml`` custom_data entry (written when the bag is closed)."""
        self.writer.set_custom_data(key, value)

    def write_raw(self, topic: str, log_time_ns: int, raw: bytes | memoryview) -> None:
        """Write at an explicit log time (recovery keeps the recorded ones)."""
        self.writer.write(self.connections[topic], log_time_ns, raw)
        self.count += 1

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *_) -> None:
        self.close()


def merge_bags(shards: list[Path], out: Path) -> None:
    """One bag folder ``out`` of the shard bags (each written by :class:`BagWriter` for its own
    range of global steps): their storage files moved in as ``<out>_<i>.<ext>``, in order, and
    one ``metadata.yaml`` listing them, with the topics' counts summed and the shards' common
    custom data. The shard folders are removed."""
    import yaml

    metas = []
    for folder in shards:
        meta = yaml.safe_load((Path(folder) / "metadata.yaml").read_text())
        metas.append(meta["rosbag2_bagfile_information"])
    first = metas[0]
    for folder, meta in zip(shards, metas, strict=True):
        for key in ("storage_identifier", "version", "custom_data", "compression_mode"):
            if meta.get(key) != first.get(key):
                raise BagError(f"{folder}: {key} differs from the first shard's")
        names = [t["topic_metadata"]["name"] for t in meta["topics_with_message_count"]]
        if names != [t["topic_metadata"]["name"] for t in first["topics_with_message_count"]]:
            raise BagError(f"{folder}: topics differ from the first shard's")
    out.mkdir(parents=True)
    files, paths = [], []
    counts = [0] * len(first["topics_with_message_count"])
    for folder, meta in zip(shards, metas, strict=True):
        for entry in meta["files"]:
            src = Path(folder) / entry["path"]
            name = f"{out.name}_{len(paths)}{src.suffix}"
            src.rename(out / name)
            files.append({**entry, "path": name})
            paths.append(name)
        for j, t in enumerate(meta["topics_with_message_count"]):
            counts[j] += t["message_count"]
        (Path(folder) / "metadata.yaml").unlink()
        Path(folder).rmdir()
    start = min(f["starting_time"]["nanoseconds_since_epoch"] for f in files)
    end = max(
        f["starting_time"]["nanoseconds_since_epoch"] + f["duration"]["nanoseconds"] for f in files
    )
    merged = {
        **first,
        "relative_file_paths": paths,
        "files": files,
        "message_count": sum(counts),
        "starting_time": {"nanoseconds_since_epoch": start},
        "duration": {"nanoseconds": end - start},
        "topics_with_message_count": [
            {**t, "message_count": c}
            for t, c in zip(first["topics_with_message_count"], counts, strict=True)
        ],
    }
    text = yaml.safe_dump({"rosbag2_bagfile_information": merged}, sort_keys=False)
    (out / "metadata.yaml").write_text(text)


#: where a Chunk record's uncompressed_crc sits: opcode (1), record length (8), message start
#: and end time (8 + 8), uncompressed size (8)
_CHUNK_CRC_AT = 1 + 8 + 24


def _write_chunk_crcs(storage: McapWriter) -> None:
    """rosbags' MCAP writer stores every chunk's CRC as 0 (not computed), so a corrupt chunk
    reads back silently. Fill it in as each chunk closes: the CRC-32 of the chunk's records,
    before compression (MCAP's ``uncompressed_crc``), patched into the record just written.
    Uses rosbags internals (pinned in requirements.txt), as :meth:`BagWriter.write_steps` does."""
    close = storage.close_chunk

    def close_chunk() -> None:
        crc = crc32(storage.chunk.bio.getbuffer())
        start = storage.bio.tell()
        close()
        end = storage.bio.tell()
        storage.bio.seek(start + _CHUNK_CRC_AT)
        storage.bio.write(struct.pack("<I", crc))
        storage.bio.seek(end)

    storage.close_chunk = close_chunk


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
    custom_data: dict[str, str] = field(default_factory=dict)  #: metadata.yaml custom_data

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
        custom = dict(reader.storage.metadata.custom or {})  # metadata.yaml custom_data
        fields = _read_fast(reader, topics, n, num_regions, step_period_ns, p)
        if fields is None:  # sqlite3, compressed or variable-size messages
            fields = _read_slow(reader, topics, n, num_regions, step_period_ns, p)
    except BagError:
        raise
    except Exception as exc:  # noqa: BLE001 - a truncated or corrupt storage file
        raise BagError(f"{p}: corrupt bag ({exc.__class__.__name__}: {exc})") from None
    finally:
        reader.close()
    states, pose_steps = fields["states"], fields["pose_steps"]
    run_start = pose_steps == 0
    if not run_start[0]:
        raise BagError(f"{p}: the first pose is not a run start (stamp step {pose_steps[0]})")
    run = np.cumsum(run_start) - 1
    step_in_run = np.arange(n) - np.flatnonzero(run_start)[run]
    if not np.array_equal(step_in_run, pose_steps):
        raise BagError(f"{p}: pose stamps are not consecutive within runs")
    starts = np.flatnonzero(run_start)
    a_steps = fields["action_steps"]
    actions = _place(
        p, ACTION_TOPIC, fields["actions"], np.cumsum(a_steps == 0) - 1, a_steps, starts, n
    )
    placed = {
        topic: _place_arrays(p, topic, fields["arrays"][topic], fields["header"], starts, n, counts)
        for topic in (REWARDS_TOPIC, LAMBDA_TOPIC)
    }
    done = np.ones(n, dtype=bool)
    done[:-1] = run[1:] != run[:-1]
    next_states = np.where(done[:, None], np.nan, np.roll(states, -1, axis=0))
    return Transitions(
        states,
        placed[LAMBDA_TOPIC],
        actions,
        placed[REWARDS_TOPIC],
        next_states,
        run,
        step_in_run,
        done,
        fields["labels"],
        custom,
    )


def _place_arrays(
    p: Path, topic: str, data: np.ndarray, header: bool, starts: np.ndarray, n: int, counts: dict
) -> np.ndarray:
    """The rows of an array topic: ``data`` is its messages in log-time order, with ``[values,
    run, step]`` columns when the arrays carry their step (``header``)."""
    if not header:  # the k-th message is global step k; lambda_T may follow
        if len(data) not in ((n, n + 1) if topic == LAMBDA_TOPIC else (n,)):
            raise BagError(f"{p}: steps are incomplete, messages per topic {counts}")
        return data[:n]
    ids = data[:, -2]
    change = np.ones(len(ids), dtype=bool)  # the i-th run identity to appear is the i-th run
    change[1:] = ids[1:] != ids[:-1]
    seen: set[float] = set()
    for j, rid in enumerate(ids[change].tolist()):
        if rid in seen:
            k = int(np.flatnonzero(change)[j])
            raise BagError(f"{p}: {topic} message {k} returns to run {rid:.0f}, which had ended")
        seen.add(rid)
    steps = data[:, -1].astype(np.int64)
    return _place(p, topic, data[:, :-2], np.cumsum(change) - 1, steps, starts, n)


def _place(
    p: Path,
    topic: str,
    values: np.ndarray,
    run_of: np.ndarray,
    steps: np.ndarray,
    starts: np.ndarray,
    n: int,
) -> np.ndarray:
    """One row per step of the bag's runs (``starts``, from the poses) from messages that carry
    their run index ``run_of`` and step: a re-sent copy is read once; a copy with other
    values, a step outside its run and a step without a message fail naming the topic and the
    step. Messages of the step after a run's last pose are not rows: the multiplier after the
    last step (lambda_T), and a step the sim was killed in, whose pose it did not get out."""
    lengths = np.diff(np.append(starts, n))
    if len(run_of) and run_of[-1] + 1 != len(starts):
        raise BagError(
            f"{p}: {topic} belongs to {run_of[-1] + 1} run(s), the poses to {len(starts)}"
        )
    beyond = 2 if topic == LAMBDA_TOPIC else 1  # lambda: also the one after the killed step
    limit = lengths[run_of]
    bad = (steps < 0) | (steps >= limit + beyond)
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise BagError(
            f"{p}: {topic} message {k} is of step {steps[k]}, outside its run of "
            f"{lengths[run_of[k]]} steps"
        )
    rows = starts[run_of] + steps
    keep = steps < limit
    if not keep.all():
        rows, values = rows[keep], values[keep]
    if len(rows) == n and rows[0] == 0 and rows[-1] == n - 1 and np.all(np.diff(rows) == 1):
        return values  # one message per row, in order (every bag written here)
    out = np.full((n, values.shape[1]), np.nan)
    first = np.zeros(len(rows), dtype=bool)
    first[np.unique(rows, return_index=True)[1]] = True
    out[rows[first]] = values[first]
    filled = np.zeros(n, dtype=bool)
    filled[rows[first]] = True
    differ = np.flatnonzero(~first)[np.any(out[rows[~first]] != values[~first], axis=1)]

    def where(r: int) -> str:
        return f"step {r - starts[np.searchsorted(starts, r, 'right') - 1]} (global step {r})"

    if len(differ):
        raise BagError(
            f"{p}: {topic} has two messages of {where(int(rows[differ[0]]))} that differ"
        )
    if not filled.all():
        raise BagError(f"{p}: {topic} has no message for {where(int(np.flatnonzero(~filled)[0]))}")
    return out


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

    def __init__(
        self, region_names: list[str], frame_id: str = "map", array_header: bool = True
    ) -> None:
        t = TYPESTORE.types
        #: arrays as the graph sends them, ``[run, step, values]`` (False: values alone, as in
        #: bags written before the arrays carried their step; for reading those)
        self.array_header = array_header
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
            if array_header:
                s["run"], s["step"] = (-7777.125, "<d"), (-8888.375, "<d")
                values = [-7777.125, -8888.375, *values]
            dim = t["std_msgs/msg/MultiArrayDimension"](label=label, size=m, stride=m)
            header = 2 if array_header else 0
            layout = t["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=header)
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
        runs: np.ndarray | None = None,
    ) -> dict[str, np.ndarray]:
        """``(n, size)`` uint8 arrays of serialised messages per topic for n steps. ``runs``:
        the run identity of each step (default: runs counted from 0, a run starting at each
        step 0)."""
        n = len(steps_in_run)
        if runs is None:
            runs = np.cumsum(np.asarray(steps_in_run) == 0) - 1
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
            if self.array_header:
                self._put(buf, off["run"], runs, "<f8")
                self._put(buf, off["step"], steps_in_run, "<f8")
            out[topic] = buf
        return out


_STEP_TOPICS = [POSE_TOPIC, REWARDS_TOPIC, LAMBDA_TOPIC, ACTION_TOPIC]


def _read_slow(reader, topics, n, m, step_period_ns, p) -> dict:
    """Decode message by message (any storage)."""
    stamped: dict[str, list[tuple[float, float, int]]] = {POSE_TOPIC: [], ACTION_TOPIC: []}
    arrays: dict[str, list[np.ndarray]] = {REWARDS_TOPIC: [], LAMBDA_TOPIC: []}
    labels: list[str] = []
    header: bool | None = None
    for conn, _, raw in reader.messages(connections=[topics[t] for t in _STEP_TOPICS]):
        topic = conn.topic
        msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
        if topic in (POSE_TOPIC, ACTION_TOPIC):
            st = msg.header.stamp
            step = round((st.sec * 1_000_000_000 + st.nanosec) / step_period_ns)
            xy = msg.pose.position if topic == POSE_TOPIC else msg.vector
            stamped[topic].append((xy.x, xy.y, step))
            continue
        k = len(arrays[topic])
        offset = int(msg.layout.data_offset)
        if header is None:
            header = offset == 2
        if offset != (2 if header else 0):
            raise BagError(
                f"{p}: {topic} message {k} has data_offset {offset}, unlike the first array's"
            )
        data = np.asarray(msg.data, dtype=np.float64)
        values = data[offset:]
        if m is None:
            m = len(values)
        if len(values) != m:
            raise BagError(
                f"{p}: {topic} message {k} has {len(values)} values, the config has {m} regions"
            )
        if not labels and msg.layout.dim:
            labels = _region_names(msg.layout.dim[0].label)
        arrays[topic].append(np.concatenate([values, data[:offset]]))
    if len(stamped[POSE_TOPIC]) != n:  # the k-th pose (in log-time order) is global step k
        raise BagError(f"{p}: {POSE_TOPIC} has {len(stamped[POSE_TOPIC])} messages, not {n}")
    poses, acts = (np.array(stamped[t]).reshape(-1, 3) for t in (POSE_TOPIC, ACTION_TOPIC))
    return {
        "states": poses[:, :2],
        "actions": acts[:, :2],
        "pose_steps": poses[:, 2].astype(np.int64),
        "action_steps": acts[:, 2].astype(np.int64),
        "arrays": {t: np.array(v).reshape(len(v), -1) for t, v in arrays.items()},
        "header": bool(header),
        "labels": labels,
    }


def _read_fast(reader, topics, n, m, step_period_ns, p) -> dict | None:
    """Vectorised decoding of uncompressed MCAP chunks through their message indexes.

    Each topic's messages have one fixed size in this schema, so a field sits at a fixed offset
    (found by serialising a template with the bag's frame id and region labels) and a chunk's
    values are gathered with one numpy indexing per field. ``None``: use the slow path."""
    storages = getattr(reader.storage, "storages", [])
    if not storages or not all(hasattr(st, "chunks") for st in storages):
        return None
    if any(c.compression for st in storages for c in st.chunks):
        return None
    pending = []  # chunks read before the first message of every topic was seen
    first: dict[str, bytes] = {}
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {t: [] for t in _STEP_TOPICS}
    enc = None
    names: list[str] = []
    for f, chunk, cid in _chunks(storages):
        f.seek(chunk.chunk_start_offset)
        rec = f.read(chunk.chunk_length)
        comp_len = struct.unpack_from("<I", rec, 9 + 28)[0]
        buf = np.frombuffer(rec, dtype=np.uint8, offset=9 + 28 + 4 + comp_len + 8)
        crc = struct.unpack_from("<I", rec, _CHUNK_CRC_AT)[0]
        if crc and crc32(buf) != crc:  # 0: not computed (bags of older writers)
            raise BagError(
                f"{p}: the MCAP chunk at byte {chunk.chunk_start_offset} fails its CRC "
                f"(stored {crc:08x}, computed {crc32(buf):08x}): the file is corrupt"
            )
        f.seek(min(chunk.message_index_offsets.values()))
        index = f.read(chunk.message_index_length)
        entries = {}
        pos = 0
        while pos + 15 <= len(index):
            op, length = struct.unpack_from("<BQ", index, pos)
            channel, nbytes = struct.unpack_from("<HI", index, pos + 9)
            if op == 0x07 and channel in cid and nbytes:
                pairs = np.frombuffer(
                    index, dtype="<u8", count=nbytes // 8, offset=pos + 15
                ).reshape(-1, 2)
                topic = cid[channel]
                entries[topic] = (pairs[:, 0], pairs[:, 1].astype(np.int64))
                if topic not in first:
                    at = int(pairs[0, 1])
                    size = struct.unpack_from("<Q", buf, at + 1)[0] - 22
                    first[topic] = bytes(buf[at + 31 : at + 31 + size])
            pos += 9 + length
        pending.append((buf, entries))
        if enc is None:
            if set(first) != set(_STEP_TOPICS):
                continue
            pose0 = TYPESTORE.deserialize_cdr(first[POSE_TOPIC], SCHEMA[POSE_TOPIC][0])
            lam0 = TYPESTORE.deserialize_cdr(first[LAMBDA_TOPIC], SCHEMA[LAMBDA_TOPIC][0])
            header = int(lam0.layout.data_offset)
            if header not in (0, 2):
                return None
            if m is not None and len(lam0.data) - header != m:
                raise BagError(
                    f"{p}: {LAMBDA_TOPIC} message 0 has {len(lam0.data) - header} values, "
                    f"the config has {m} regions"
                )
            m = len(lam0.data) - header
            names = _region_names(lam0.layout.dim[0].label) if lam0.layout.dim else []
            if len(names) != m:
                return None
            enc = StepEncoder(names, pose0.header.frame_id, array_header=header == 2)
            sizes = {t: len(enc.templates[t][0]) for t in _STEP_TOPICS}
            if any(len(first[t]) != sizes[t] for t in _STEP_TOPICS):
                return None
        for cbuf, centries in pending:  # decode now; the raw chunk is dropped after
            for topic, (logs, offsets) in centries.items():
                if np.any(_gather(cbuf, offsets + 1, "<u8") - 22 != sizes[topic]):
                    return None
                parts[topic].append((logs, _fields(cbuf, offsets + 31, topic, enc, m)))
        pending = []
    if enc is None:
        return None
    out: dict = {"labels": names, "header": enc.array_header, "arrays": {}}
    for topic in _STEP_TOPICS:
        logs = np.concatenate([x[0] for x in parts[topic]]).astype(np.int64)
        vals = np.concatenate([x[1] for x in parts[topic]])
        if len(logs) > 1 and not np.all(logs[1:] > logs[:-1]):
            order = np.argsort(logs, kind="stable")
            logs, vals = logs[order], vals[order]
        if topic in (REWARDS_TOPIC, LAMBDA_TOPIC):  # placed by their steps (_place_arrays)
            out["arrays"][topic] = vals
            continue
        # the k-th pose (in log-time order) is global step k; actions are placed by step
        if topic == POSE_TOPIC and len(vals) != n:
            raise BagError(f"{p}: {topic} has {len(vals)} messages, not {n}")
        out["states" if topic == POSE_TOPIC else "actions"] = vals[:, :2]
        steps = np.rint(vals[:, 2] / step_period_ns).astype(np.int64)
        out["pose_steps" if topic == POSE_TOPIC else "action_steps"] = steps
    return out


def _chunks(storages):
    """Every chunk of every MCAP file of the bag, in file order, with the open file and the
    file's own channel ids of the step topics."""
    for mcap in storages:
        cid = {ch.id: ch.topic for ch in mcap.channels.values() if ch.topic in _STEP_TOPICS}
        with open(mcap.path, "rb") as f:
            for chunk in mcap.chunks:
                yield f, chunk, cid


def _gather(buf: np.ndarray, at: np.ndarray, dtype: str) -> np.ndarray:
    """``buf`` read as ``dtype`` at the byte offsets ``at``. Evenly spaced offsets (chunks of
    whole steps, as generate_demos writes them) are one strided view; others a fancy take."""
    size = np.dtype(dtype).itemsize
    at = at.astype(np.int64)
    if len(at) > 1:
        stride = int(at[1] - at[0])
        if (
            stride > 0
            and at[-1] - at[0] == stride * (len(at) - 1)
            and np.all(np.diff(at) == stride)
        ):
            view = np.ndarray(
                (len(at),), dtype=dtype, buffer=buf, offset=int(at[0]), strides=(stride,)
            )
            return view.copy()
    idx = at[:, None] + np.arange(size)
    return np.ascontiguousarray(buf[idx]).view(dtype).reshape(-1)


def _fields(
    buf: np.ndarray, data_at: np.ndarray, topic: str, enc: StepEncoder, m: int
) -> np.ndarray:
    off = enc.templates[topic][1]
    if topic in (POSE_TOPIC, ACTION_TOPIC):
        cols = [_gather(buf, data_at + off["x"], "<f8"), _gather(buf, data_at + off["y"], "<f8")]
        sec = _gather(buf, data_at + off["sec"], "<i4").astype(np.int64)
        nsec = _gather(buf, data_at + off["nanosec"], "<u4").astype(np.int64)
        cols.append((sec * 1_000_000_000 + nsec).astype(np.float64))  # the stamp
        return np.stack(cols, axis=1)
    cols = [f"v{i}" for i in range(m)] + (["run", "step"] if enc.array_header else [])
    return np.stack([_gather(buf, data_at + off[c], "<f8") for c in cols], axis=1)
