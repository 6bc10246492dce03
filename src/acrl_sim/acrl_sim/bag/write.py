"""Writing acrl bags: :class:`BagWriter` (raw CDR by topic and global step, with each MCAP
chunk's CRC), :func:`merge_bags` for shards, and :class:`StepEncoder`, which encodes a block of
steps' messages at once (the demo generator's fast path)."""

from __future__ import annotations

import struct
import threading
from collections import defaultdict, deque
from collections.abc import Callable
from io import BytesIO
from pathlib import Path

import numpy as np
from isal.isal_zlib import crc32  # the CRC-32 of zlib, 5x faster here (ISA-L)
from rosbags.rosbag2 import Writer
from rosbags.rosbag2.storage_mcap import McapWriter, PendingChunk

from acrl_sim.bag.codecs import COMPRESSIONS, DEFAULT_COMPRESSION, compressor
from acrl_sim.bag.schema import (
    ACTION_TOPIC,
    CLOCK_TOPIC,
    DEFAULT_STEP_PERIOD_NS,
    LAMBDA_TOPIC,
    LEGACY_ARRAY_TYPE,
    POSE_TOPIC,
    REWARDS_TOPIC,
    SCHEMA,
    STEP_QOS,
    STORAGES,
    TYPESTORE,
    VALUES_TYPE,
    BagError,
    log_time,
)


class BagWriter:
    """Open a bag folder with every schema topic, write raw CDR messages by global step."""

    def __init__(
        self,
        path: str | Path,
        storage: str = "mcap",
        step_period_ns: int = DEFAULT_STEP_PERIOD_NS,
        custom_data: dict[str, str] | None = None,
        compression: str | None = None,
        write_behind: bool = False,
    ) -> None:
        """``write_behind``: an MCAP file's writes go to the disk on a thread of their own
        (:class:`WriteBehind`), so that a caller with work between its writes (the demo
        generator's rollout) is not held while the kernel takes the bytes. A process killed
        mid-bag then loses what waits in the queue as well as the open chunk, so the recorder
        keeps it off."""
        if compression is None:  # the default codec for MCAP; sqlite3 has no chunks
            compression = DEFAULT_COMPRESSION if storage == "mcap" else "none"
        if storage not in STORAGES:
            raise BagError(f"{path}: storage {storage!r} is not one of {sorted(STORAGES)}")
        if compression not in COMPRESSIONS:
            raise BagError(
                f"{path}: compression {compression!r} is not one of {sorted(COMPRESSIONS)}"
            )
        if compression != "none" and storage != "mcap":
            raise BagError(f"{path}: compression {compression!r} needs the mcap storage")
        #: MCAP's name of the chunks' compression ('' for none) and its compressor
        self.codec = (COMPRESSIONS[compression], compressor(compression))
        self.path = Path(path)
        self.step_period_ns = step_period_ns
        self.writer = Writer(self.path, version=9, storage_plugin=STORAGES[storage])
        for key, value in (custom_data or {}).items():  # metadata.yaml custom_data (provenance)
            self.writer.set_custom_data(key, value)
        self.writer.open()
        storage = getattr(self.writer, "storage", None)
        self.behind: WriteBehind | None = None
        if isinstance(storage, McapWriter):  # every chunk, the per-message ones too, is ours
            if write_behind:
                storage.bio = self.behind = WriteBehind(storage.bio, self.path)
            storage.close_chunk = lambda: _write_chunk(
                storage, _NO_RECORDS, [], 2**63 - 1, 0, self.codec
            )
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

        For MCAP, about 1 MiB of steps at a time becomes one chunk built in numpy: its message
        records, its CRC, its compression, its message index and its chunk index, written
        straight to the file, so that writing costs about what its bytes do (rosbags' writer
        keeps one Python tuple per message for the index). rosbags' writer still writes the
        summary on close, from the chunk indexes and counts kept here; this uses its internals
        (pinned in requirements.txt). Other storages take the one-message-at-a-time path."""
        order = [t for t, _ in sorted(SCHEMA.items(), key=lambda kv: kv[1][1])]
        n = len(msgs[order[0]])
        storage = getattr(self.writer, "storage", None)
        if not isinstance(storage, McapWriter):
            for i in range(n):
                for topic in order:
                    self.write(topic, first_step + i, msgs[topic][i].data)
            return
        sizes = [31 + msgs[t].shape[1] for t in order]
        step_bytes = sum(sizes)
        per_chunk = max(1, 2**20 // step_bytes)
        ids = [self.connections[t].id for t in order]
        ranks = [SCHEMA[t][1] for t in order]
        for s0 in range(0, n, per_chunk):
            k = min(per_chunk, n - s0)
            g = first_step + s0 + np.arange(k, dtype=np.int64)
            t0 = g * self.step_period_ns
            block = np.empty((k, step_bytes), dtype=np.uint8)
            col, index = 0, []
            for topic, size, cid, rank in zip(order, sizes, ids, ranks, strict=True):
                ts = (t0 + rank).astype("<u8")
                head = np.zeros(k, dtype=_MESSAGE_HEAD)
                head["op"], head["len"], head["ch"] = 0x05, size - 9, cid
                head["log"], head["pub"] = ts, ts
                block[:, col : col + 31] = head.view(np.uint8).reshape(k, 31)
                block[:, col + 31 : col + size] = msgs[topic][s0 : s0 + k]
                index.append((cid, ts, np.arange(k, dtype="<u8") * step_bytes + col))
                col += size
            t_min = int(t0[0]) + min(ranks)
            t_max = int(t0[-1]) + max(ranks)
            _write_chunk(storage, block.reshape(-1), index, t_min, t_max, self.codec)
            for cid in ids:
                storage.channel_stats[cid] += k
                self.writer.counts[cid] += k
            storage.message_start_time = min(storage.message_start_time, t_min)
            storage.message_end_time = max(storage.message_end_time, t_max)
            self.writer.min_timestamp = min(self.writer.min_timestamp, t_min)
            self.writer.max_timestamp = max(self.writer.max_timestamp, t_max)
            self.count += k * len(order)

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``metadata.yaml`` custom_data entry (written when the bag is closed)."""
        self.writer.set_custom_data(key, value)

    def write_raw(self, topic: str, log_time_ns: int, raw: bytes | memoryview) -> None:
        """Write at an explicit log time (recovery keeps the recorded ones)."""
        self.writer.write(self.connections[topic], log_time_ns, raw)
        self.count += 1

    def close(self) -> None:
        try:
            self.writer.close()
        finally:  # a failed write stops rosbags' close midway: the thread and file still end
            if self.behind is not None and not self.behind.f.closed:
                self.behind.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *_) -> None:
        self.close()


class WriteBehind:
    """A binary file whose writes are done in order on a thread of its own: :meth:`write`
    queues the bytes and returns, :meth:`tell` counts what was queued, :meth:`close` waits for
    the queue. The write system call releases the GIL, so the caller's thread runs meanwhile;
    only the copy into the kernel's page cache is on the other thread.

    Writes under :data:`SMALL` bytes are gathered into one. At most :data:`LIMIT` bytes wait:
    about one batch of the demo generator (500 runs of 1,000 thesis steps, 260 MB), so that a
    batch's writes overlap the next batch's rollout. A write that fails stops the writing;
    the next call (or :meth:`close`) raises it as one :class:`BagError` naming the file. The
    caller must not change a buffer after handing it over (the chunks are new arrays)."""

    SMALL = 1 << 16
    LIMIT = 256 << 20

    def __init__(self, f, path: Path) -> None:
        self.f, self.path = f, path
        self.pos = f.tell()
        self.small = bytearray()
        self.error: OSError | None = None
        self.items: deque = deque()  # (bytes-like or None to stop, its size)
        self.queued = 0
        self.cond = threading.Condition()
        self.thread = threading.Thread(target=self._run, name="bag-write-behind", daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while True:
            with self.cond:
                while not self.items:
                    self.cond.wait()
                item, n = self.items[0]
            if item is None:
                return
            if self.error is None:
                try:
                    view = memoryview(item).cast("B")
                    while view:  # a raw file may take part of it
                        view = view[self.f.write(view) :]
                except OSError as exc:
                    self.error = exc  # what is queued after it is dropped unwritten
            with self.cond:
                self.items.popleft()
                self.queued -= n
                self.cond.notify_all()

    def _put(self, item, n: int) -> None:
        with self.cond:
            while self.queued and self.queued + n > self.LIMIT:
                self.cond.wait()
            self.items.append((item, n))
            self.queued += n
            self.cond.notify_all()

    def _raise(self) -> None:
        if self.error is not None:
            why = self.error.strerror or str(self.error)
            raise BagError(f"{self.path}: writing the bag failed ({why})")

    def _put_small(self) -> None:
        if self.small:
            self._put(bytes(self.small), len(self.small))
            self.small.clear()

    def write(self, data) -> int:
        self._raise()
        view = memoryview(data)  # a bytearray's += of a numpy array would be numpy's add
        n = view.nbytes
        if n < self.SMALL:
            self.small += view
            if len(self.small) >= self.SMALL:
                self._put_small()
        else:
            self._put_small()
            self._put(data, n)
        self.pos += n
        return n

    def tell(self) -> int:
        return self.pos

    def close(self) -> None:
        if self.thread.is_alive():
            self._put_small()
            self._put(None, 0)
            self.thread.join()
        try:
            self.f.close()  # it flushes what the file still buffers, and closes even if that fails
        except OSError as exc:
            self.error = self.error or exc
        self._raise()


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


#: a message record's head: opcode, record length, channel, sequence, log and publish time
_MESSAGE_HEAD = np.dtype(
    [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("log", "<u8"), ("pub", "<u8")]
)
_NO_RECORDS = np.zeros(0, dtype=np.uint8)


def _write_chunk(
    storage: McapWriter,
    block: np.ndarray,
    index: list[tuple[int, np.ndarray, np.ndarray]],
    t_min: int,
    t_max: int,
    codec: tuple[str, Callable],
) -> None:
    """One MCAP chunk of the records rosbags' writer holds (schemas, channels, messages it was
    given one at a time) followed by ``block`` (message records; ``index``: each channel's log
    times and offsets in ``block``), written to the file with its CRC-32 over the records
    (rosbags leaves 0), compressed with ``codec`` (MCAP's name, compressor), then its message index;
    its chunk index is kept for the summary rosbags writes on close."""
    pending = storage.chunk
    prefix = pending.bio.getvalue()
    pairs: dict[int, list[np.ndarray]] = defaultdict(list)
    for cid, msgs in pending.msgs.items():
        if msgs:
            pairs[cid].append(np.asarray(msgs, dtype="<u8").reshape(-1, 2))
            t_min = min(t_min, pending.message_start_time)
            t_max = max(t_max, pending.message_end_time)
    for cid, ts, offsets in index:
        pairs[cid].append(np.stack([ts, offsets + len(prefix)], axis=1).astype("<u8"))
    records = np.concatenate([np.frombuffer(prefix, np.uint8), block]) if prefix else block
    data = codec[1](records)
    name = codec[0].encode()
    f = storage.bio
    chunk_start = f.tell()
    length = 8 + 8 + 8 + 4 + 4 + len(name) + 8 + len(data)
    f.write(struct.pack("<BQQQQI", 0x06, length, t_min, t_max, len(records), crc32(records)))
    f.write(struct.pack("<I", len(name)) + name + struct.pack("<Q", len(data)))
    f.write(data)
    chunk_end = f.tell()
    where = []
    for cid, parts in pairs.items():
        entries = np.concatenate(parts) if len(parts) > 1 else parts[0]
        where.append((cid, f.tell()))
        f.write(struct.pack("<BQHI", 0x07, 6 + entries.nbytes, cid, entries.nbytes))
        f.write(entries.tobytes())
    rec = BytesIO()
    rec.write(
        struct.pack("<QQQQI", t_min, t_max, chunk_start, chunk_end - chunk_start, 10 * len(where))
    )
    for cid, at in where:
        rec.write(struct.pack("<HQ", cid, at))
    rec.write(struct.pack("<QI", f.tell() - chunk_end, len(name)) + name)
    rec.write(struct.pack("<QQ", len(data), len(records)))
    storage.chunks.append(rec)
    storage.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), defaultdict(list))


def _template(msgtype: str, fill, store=TYPESTORE) -> tuple[bytes, dict[str, tuple[int, str]]]:
    """Serialise a message with sentinel values; return it and each field's byte offset and
    struct format."""
    sentinels = {}
    msg = fill(sentinels)
    raw = bytes(store.serialize_cdr(msg, msgtype))
    offsets = {}
    for name, (value, fmt) in sentinels.items():
        at = raw.find(struct.pack(fmt, value))
        if at < 0 or raw.find(struct.pack(fmt, value), at + 1) >= 0:
            raise AssertionError(f"template field {name} of {msgtype} not unique")
        offsets[name] = (at, fmt)
    return raw, offsets


class StepEncoder:
    """Vectorised CDR encoding of a batch of steps: one template per topic, fields patched in
    with numpy, so generating millions of messages needs no per-message Python objects."""

    #: the forms of the per-region values: the graph's ``acrl_interfaces/msg/StepValues``, and,
    #: for reading bags written before it, ``std_msgs/msg/Float64MultiArray`` with ``[run, step,
    #: values]`` (``header``) or the values alone (``bare``, before the values carried a step)
    ARRAY_FORMS = ("typed", "header", "bare")

    def __init__(
        self,
        region_names: list[str],
        frame_id: str = "map",
        arrays: str = "typed",
        typestore=TYPESTORE,
    ) -> None:
        """``typestore``: the message definitions to encode (a bag's own, to read it)."""
        if arrays not in self.ARRAY_FORMS:
            raise ValueError(f"arrays {arrays!r}: one of {', '.join(self.ARRAY_FORMS)}")
        t = typestore.types
        self.arrays = arrays
        #: the values carry their run and step
        self.array_header = arrays != "bare"
        Time, Header = t["builtin_interfaces/msg/Time"], t["std_msgs/msg/Header"]
        label = "region:" + ",".join(region_names)
        m = len(region_names)
        self.m = m
        self.names = list(region_names)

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

        def values(s):
            h = header(s)
            vals = [1000.5 + 17.25 * i for i in range(m)]
            for i, v in enumerate(vals):
                s[f"v{i}"] = (v, "<d")
            s["run"], s["step"] = (0x7A5A_5A5A_5A5A_5A01, "<Q"), (0x7B5B_5B5B_5B5B_5B02, "<Q")
            h.frame_id = ""
            tagged = {"tag": np.zeros(0, dtype=np.uint8)}  # empty in a bag
            fields = {f for f, _ in typestore.fielddefs[VALUES_TYPE][1]}
            return t[VALUES_TYPE](
                header=h,
                run=s["run"][0],
                step=s["step"][0],
                names=list(region_names),
                values=np.array(vals, dtype=np.float64),
                **(tagged if "tag" in fields else {}),
            )

        def array(s):
            values = [1000.5 + 17.25 * i for i in range(m)]
            for i, v in enumerate(values):
                s[f"v{i}"] = (v, "<d")
            if self.array_header:
                s["run"], s["step"] = (-7777.125, "<d"), (-8888.375, "<d")
                values = [-7777.125, -8888.375, *values]
            dim = t["std_msgs/msg/MultiArrayDimension"](label=label, size=m, stride=m)
            header = 2 if self.array_header else 0
            layout = t["std_msgs/msg/MultiArrayLayout"](dim=[dim], data_offset=header)
            return t[LEGACY_ARRAY_TYPE](layout=layout, data=np.array(values, dtype=np.float64))

        #: the message type of the per-region values in this form
        self.array_type = VALUES_TYPE if arrays == "typed" else LEGACY_ARRAY_TYPE
        fill = values if arrays == "typed" else array
        self.templates = {
            POSE_TOPIC: _template(SCHEMA[POSE_TOPIC][0], pose, typestore),
            ACTION_TOPIC: _template(SCHEMA[ACTION_TOPIC][0], action, typestore),
            CLOCK_TOPIC: _template(SCHEMA[CLOCK_TOPIC][0], clock, typestore),
            REWARDS_TOPIC: _template(self.array_type, fill, typestore),
            LAMBDA_TOPIC: _template(self.array_type, fill, typestore),
        }

    def _batch(self, topic: str, n: int) -> tuple[np.ndarray, dict[str, int]]:
        raw, offsets = self.templates[topic]
        return np.tile(np.frombuffer(raw, dtype=np.uint8), (n, 1)), offsets

    @staticmethod
    def _put(buf: np.ndarray, field: tuple[int, str], values: np.ndarray) -> None:
        at, fmt = field
        v = np.ascontiguousarray(values, dtype=fmt)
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
            self._put(buf, off["sec"], sec)
            self._put(buf, off["nanosec"], nsec)
            if topic != CLOCK_TOPIC:
                xy = states if topic == POSE_TOPIC else actions
                self._put(buf, off["x"], xy[:, 0])
                self._put(buf, off["y"], xy[:, 1])
            out[topic] = buf
        for topic, values in ((REWARDS_TOPIC, rewards), (LAMBDA_TOPIC, lambdas)):
            buf, off = self._batch(topic, n)
            for i in range(self.m):
                self._put(buf, off[f"v{i}"], values[:, i])
            if self.array_header:
                self._put(buf, off["run"], runs)
                self._put(buf, off["step"], steps_in_run)
            if self.arrays == "typed":
                self._put(buf, off["sec"], sec)
                self._put(buf, off["nanosec"], nsec)
            out[topic] = buf
        return out
