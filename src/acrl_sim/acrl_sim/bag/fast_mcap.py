"""The fast MCAP reader: chunks decoded as numpy arrays, every chunk's CRC and every step
checked. Compressed chunks (lz4, zstd) are decompressed chunk by chunk on a few threads (the
codecs, the CRC and numpy's copies release the GIL), each chunk's fields gathered as it comes.
It is the one place that depends on rosbags' internals (its MCAP storage's chunk index); any bag
it cannot take (sqlite3, an unknown codec, variable-size messages) returns None and is read
message by message."""

from __future__ import annotations

import mmap
import struct
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from isal.isal_zlib import crc32  # the CRC-32 of zlib, 5x faster here (ISA-L)

from acrl_sim.bag.codecs import CHOICE_OF, CodecError, decompress
from acrl_sim.bag.schema import (
    ACTION_TOPIC,
    LAMBDA_TOPIC,
    POSE_TOPIC,
    REWARDS_TOPIC,
    SCHEMA,
    STEP_TOPICS,
    TYPESTORE,
    VALUES_TYPE,
    BagError,
    region_names,
)
from acrl_sim.bag.write import StepEncoder

#: threads that decompress, check and gather chunks (2 cores here: more only queue)
THREADS = 2


def read_fast(reader, topics, n, m, step_period_ns, p, store=TYPESTORE) -> dict | None:
    """Vectorised decoding of MCAP chunks through their message indexes.

    Each topic's messages have one fixed size in this schema, so a field sits at a fixed offset
    (found by serialising a template with the bag's frame id and region labels). The message
    indexes say how many messages of each topic every chunk holds, so every output array is
    allocated once and each chunk's fields are copied straight into their rows, one strided
    copy per field (gathered row by row where a chunk's records are not evenly spaced). The
    chunks are read on :data:`THREADS` threads after the first ones, read in order until
    every topic's first message gave the template. ``None``: use the slow path."""
    storages = getattr(reader.storage, "storages", [])
    if not storages or not all(hasattr(st, "chunks") for st in storages):
        return None
    if any(c.compression not in CHOICE_OF for st in storages for c in st.chunks):
        return None
    chunks = [(view, chunk, _index(view, chunk, cid)) for view, chunk, cid in _chunks(storages)]
    first: dict[str, bytes] = {}
    held = {}  # records of the chunks read before the template was known
    enc = None
    for i, (view, chunk, entries) in enumerate(chunks):
        held[i] = records = _records_of(view, chunk, p)
        for topic, offsets in entries.items():
            if topic not in first:
                at = int(offsets[0])
                size = struct.unpack_from("<Q", records, at + 1)[0] - 22
                first[topic] = bytes(records[at + 31 : at + 31 + size])
        if set(first) == set(STEP_TOPICS):
            enc, m = _template(first, topics[LAMBDA_TOPIC].msgtype, m, p, store)
            break
    if enc is None:
        return None
    sizes = {t: len(enc.templates[t][0]) for t in STEP_TOPICS}
    if any(len(first[t]) != sizes[t] for t in STEP_TOPICS):
        return None
    counts = {t: [len(e.get(t, ())) for _, _, e in chunks] for t in STEP_TOPICS}
    rows = {t: np.concatenate([[0], np.cumsum(c)]).astype(np.int64) for t, c in counts.items()}
    out = Output(enc, m, {t: int(r[-1]) for t, r in rows.items()}, step_period_ns)
    dtypes = {t: _record_dtype(t, enc, m) for t in STEP_TOPICS}

    def decode(i: int) -> bool:
        view, chunk, entries = chunks[i]
        records = held.pop(i) if i in held else _records_of(view, chunk, p)
        for topic, offsets in entries.items():
            rec = _records(records, offsets, dtypes[topic])
            if np.any(rec["len"] != sizes[topic] + 22):  # after channel, sequence, two times
                return False  # a message of another size
            out.put(topic, int(rows[topic][i]), rec)
        return True

    with ThreadPoolExecutor(THREADS) as pool:
        if not all(pool.map(decode, range(len(chunks)))):
            return None
    if out.total[POSE_TOPIC] != n:
        raise BagError(f"{p}: {POSE_TOPIC} has {out.total[POSE_TOPIC]} messages, not {n}")
    return out.result()


class Output:
    """The arrays :func:`read_fast` returns, allocated once for every message of the bag, each
    chunk's fields written into its rows (chunks on different threads write different rows)."""

    def __init__(self, enc: StepEncoder, m: int, total: dict[str, int], period: int) -> None:
        self.enc, self.total, self.period = enc, total, period
        self.columns = [f"v{i}" for i in range(m)] + (["run", "step"] if enc.array_header else [])
        self.logs = {t: np.empty(k, dtype=np.uint64) for t, k in total.items()}
        self.xy = {t: np.empty((total[t], 2)) for t in (POSE_TOPIC, ACTION_TOPIC)}
        self.steps = {t: np.empty(total[t], dtype=np.int64) for t in (POSE_TOPIC, ACTION_TOPIC)}
        self.arrays = {
            t: np.empty((total[t], len(self.columns))) for t in (REWARDS_TOPIC, LAMBDA_TOPIC)
        }

    def put(self, topic: str, row: int, rec: np.ndarray) -> None:
        rows = slice(row, row + len(rec))
        self.logs[topic][rows] = rec["log"]
        if topic in self.xy:
            self.xy[topic][rows, 0], self.xy[topic][rows, 1] = rec["x"], rec["y"]
            stamp = rec["sec"].astype(np.int64) * 1_000_000_000 + rec["nanosec"]
            self.steps[topic][rows] = np.rint(stamp / self.period)
        else:
            for j, c in enumerate(self.columns):
                self.arrays[topic][rows, j] = rec[c]

    def result(self) -> dict:
        """In log-time order (every bag written here is; a recording need not be)."""
        res: dict = {"labels": self.enc.names, "header": self.enc.array_header, "arrays": {}}
        for topic, logs in self.logs.items():
            order = None
            if len(logs) > 1 and not np.all(logs[1:] > logs[:-1]):
                order = np.argsort(logs, kind="stable")
            if topic in self.arrays:
                a = self.arrays[topic]
                res["arrays"][topic] = a if order is None else a[order]
                continue
            xy, steps = self.xy[topic], self.steps[topic]
            if order is not None:
                xy, steps = xy[order], steps[order]
            # the k-th pose (in log-time order) is global step k; actions are placed by step
            key = "pose" if topic == POSE_TOPIC else "action"
            res["states" if topic == POSE_TOPIC else "actions"] = xy
            res[f"{key}_steps"] = steps
        return res


def _template(
    first: dict[str, bytes], array_type: str, m: int | None, p, store=TYPESTORE
) -> tuple[StepEncoder | None, int | None]:
    """The encoder whose templates give the field offsets, from every topic's first message
    (the per-region values typed, with or without their tag field, or an array of a bag
    written before the type), decoded with the bag's typestore."""
    pose0 = store.deserialize_cdr(first[POSE_TOPIC], SCHEMA[POSE_TOPIC][0])
    lam0 = store.deserialize_cdr(first[LAMBDA_TOPIC], array_type)
    if array_type == VALUES_TYPE:
        names, values, form = list(lam0.names), lam0.values, "typed"
    else:
        header = int(lam0.layout.data_offset)
        if header not in (0, 2):
            return None, m
        values, form = lam0.data[header:], "header" if header == 2 else "bare"
        names = region_names(lam0.layout.dim[0].label) if lam0.layout.dim else []
    if m is not None and len(values) != m:
        raise BagError(
            f"{p}: {LAMBDA_TOPIC} message 0 has {len(values)} values, the config has {m} regions"
        )
    m = len(values)
    if len(names) != m:
        return None, m
    return StepEncoder(names, pose0.header.frame_id, arrays=form, typestore=store), m


def _records_of(view: np.ndarray, chunk, p) -> np.ndarray:
    """A chunk's records, decompressed and checked against its CRC."""
    at = chunk.chunk_start_offset
    rec = view[at : at + chunk.chunk_length]
    _, _, _, _, size, crc, name_len = struct.unpack_from("<BQQQQII", rec, 0)
    name = bytes(rec[41 : 41 + name_len]).decode()
    (stored_len,) = struct.unpack_from("<Q", rec, 41 + name_len)
    stored = rec[41 + name_len + 8 : 41 + name_len + 8 + stored_len]
    try:
        records = decompress(name, stored, size)
    except CodecError as exc:
        raise BagError(
            f"{p}: the MCAP chunk at byte {at} does not decompress ({exc}): the file is corrupt"
        ) from None
    if not isinstance(records, np.ndarray):
        records = np.frombuffer(records, dtype=np.uint8)
    if crc and crc32(records) != crc:  # 0: not computed (bags of older writers)
        raise BagError(
            f"{p}: the MCAP chunk at byte {at} fails its CRC "
            f"(stored {crc:08x}, computed {crc32(records):08x}): the file is corrupt"
        )
    return records


def _index(view: np.ndarray, chunk, cid: dict[int, str]) -> dict[str, np.ndarray]:
    """Each step topic's record offsets in the chunk, from its message index records."""
    start = min(chunk.message_index_offsets.values(), default=0)
    index = view[start : start + chunk.message_index_length]
    entries = {}
    pos = 0
    while pos + 15 <= len(index):
        op, length, channel, nbytes = struct.unpack_from("<BQHI", index, pos)
        if op == 0x07 and channel in cid and nbytes:
            pairs = np.frombuffer(index, dtype="<u8", count=nbytes // 8, offset=pos + 15)
            entries[cid[channel]] = pairs[1::2].astype(np.int64)  # (log time, offset) pairs
        pos += 9 + length
    return entries


def _chunks(storages):
    """Every chunk of every MCAP file of the bag, in file order, with a read-only view of the
    file (mapped, not copied) and the file's own channel ids of the step topics."""
    for mcap in storages:
        cid = {ch.id: ch.topic for ch in mcap.channels.values() if ch.topic in STEP_TOPICS}
        with open(mcap.path, "rb") as f:
            view = np.frombuffer(mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ), np.uint8)
        for chunk in mcap.chunks:
            yield view, chunk, cid


def _record_dtype(topic: str, enc: StepEncoder, m: int) -> np.dtype:
    """The fields read from a message record of ``topic`` (opcode at 0, its length at 1, the
    log time at 15, the CDR data at 31), at their offsets in the record."""
    off = enc.templates[topic][1]
    fields = {"len": ("<u8", 1), "log": ("<u8", 15)}
    if topic in (POSE_TOPIC, ACTION_TOPIC):
        names = ["x", "y", "sec", "nanosec"]
    else:
        names = [f"v{i}" for i in range(m)] + (["run", "step"] if enc.array_header else [])
    for name in names:
        at, fmt = off[name]
        fields[name] = (fmt, 31 + at)
    return np.dtype(
        {
            "names": list(fields),
            "formats": [f for f, _ in fields.values()],
            "offsets": [o for _, o in fields.values()],
            "itemsize": 31 + len(enc.templates[topic][0]),
        }
    )


def _records(buf: np.ndarray, at: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """The records starting at byte offsets ``at`` of ``buf``, seen through ``dtype`` (its
    fields at their offsets in a record): a strided view where they are evenly spaced (whole
    steps, as every writer here leaves them), else gathered row by row. A record shorter than
    the template's is caught by its length field; one running past the buffer is a corrupt
    index."""
    k = len(at)
    if k == 0 or int(at[-1]) + dtype.itemsize > len(buf) or int(at.min()) < 0:
        raise ValueError("a message index entry points outside its chunk")
    stride = int(at[1] - at[0]) if k > 1 else dtype.itemsize
    if stride >= dtype.itemsize and np.array_equal(at, at[0] + stride * np.arange(k)):
        return np.ndarray((k,), dtype=dtype, buffer=buf, offset=int(at[0]), strides=(stride,))
    return buf[at[:, None] + np.arange(dtype.itemsize)].view(dtype).reshape(k)
