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

from acrl_sim.bag.codecs import COMPRESSIONS, decompress
from acrl_sim.bag.schema import (
    ACTION_TOPIC,
    LAMBDA_TOPIC,
    POSE_TOPIC,
    REWARDS_TOPIC,
    SCHEMA,
    STEP_TOPICS,
    TYPESTORE,
    BagError,
    region_names,
)
from acrl_sim.bag.write import StepEncoder

#: threads that decompress, check and gather chunks (2 cores here: more only queue)
THREADS = 2


def read_fast(reader, topics, n, m, step_period_ns, p) -> dict | None:
    """Vectorised decoding of MCAP chunks through their message indexes.

    Each topic's messages have one fixed size in this schema, so a field sits at a fixed offset
    (found by serialising a template with the bag's frame id and region labels) and a chunk's
    fields are copied with one strided copy each (gathered row by row where a chunk's records
    are not evenly spaced). The first chunks are read in order
    until every topic's first message gave the template; the rest go to :data:`THREADS`
    threads, in order. ``None``: use the slow path."""
    storages = getattr(reader.storage, "storages", [])
    if not storages or not all(hasattr(st, "chunks") for st in storages):
        return None
    if any(c.compression not in COMPRESSIONS.values() for st in storages for c in st.chunks):
        return None
    chunks = list(_chunks(storages))
    first: dict[str, bytes] = {}
    held = []  # (records, index) of the chunks read before the template was known
    enc = None
    for view, chunk, cid in chunks:
        records, entries = _open_chunk(view, chunk, cid, p)
        for topic, offsets in entries.items():
            if topic not in first:
                at = int(offsets[0])
                size = struct.unpack_from("<Q", records, at + 1)[0] - 22
                first[topic] = bytes(records[at + 31 : at + 31 + size])
        held.append((records, entries))
        if set(first) == set(STEP_TOPICS):
            enc, m = _template(first, m, p)
            break
    if enc is None:
        return None
    sizes = {t: len(enc.templates[t][0]) for t in STEP_TOPICS}
    if any(len(first[t]) != sizes[t] for t in STEP_TOPICS):
        return None
    rest = chunks[len(held) :]

    dtypes = {t: _record_dtype(t, enc, m) for t in STEP_TOPICS}

    def decode(records, entries) -> dict[str, np.ndarray]:
        return {t: _records(records, off, dtypes[t]) for t, off in entries.items()}

    parts: dict[str, list[np.ndarray]] = {t: [] for t in STEP_TOPICS}

    def add(decoded) -> None:
        for topic, part in decoded.items():
            parts[topic].append(part)

    for records, entries in held:
        add(decode(records, entries))
    del held
    with ThreadPoolExecutor(THREADS) as pool:
        for decoded in pool.map(lambda c: decode(*_open_chunk(*c, p)), rest):
            add(decoded)
    return _assemble(parts, enc, sizes, m, n, step_period_ns, p)


def _template(first: dict[str, bytes], m: int | None, p) -> tuple[StepEncoder | None, int | None]:
    """The encoder whose templates give the field offsets, from every topic's first message."""
    pose0 = TYPESTORE.deserialize_cdr(first[POSE_TOPIC], SCHEMA[POSE_TOPIC][0])
    lam0 = TYPESTORE.deserialize_cdr(first[LAMBDA_TOPIC], SCHEMA[LAMBDA_TOPIC][0])
    header = int(lam0.layout.data_offset)
    if header not in (0, 2):
        return None, m
    if m is not None and len(lam0.data) - header != m:
        raise BagError(
            f"{p}: {LAMBDA_TOPIC} message 0 has {len(lam0.data) - header} values, "
            f"the config has {m} regions"
        )
    m = len(lam0.data) - header
    names = region_names(lam0.layout.dim[0].label) if lam0.layout.dim else []
    if len(names) != m:
        return None, m
    return StepEncoder(names, pose0.header.frame_id, array_header=header == 2), m


def _open_chunk(view: np.ndarray, chunk, cid: dict[int, str], p):
    """A chunk's records (decompressed, CRC checked) and each step topic's record offsets from
    its message index."""
    at = chunk.chunk_start_offset
    rec = view[at : at + chunk.chunk_length]
    _, _, _, _, size, crc, name_len = struct.unpack_from("<BQQQQII", rec, 0)
    name = bytes(rec[41 : 41 + name_len]).decode()
    (stored_len,) = struct.unpack_from("<Q", rec, 41 + name_len)
    stored = rec[41 + name_len + 8 : 41 + name_len + 8 + stored_len]
    try:
        records = decompress(name, stored, size)
    except Exception as exc:  # noqa: BLE001 - lz4 and zstd raise their own kinds
        raise BagError(
            f"{p}: the MCAP chunk at byte {at} does not decompress ({name}: {exc}): the file "
            "is corrupt"
        ) from None
    if not isinstance(records, np.ndarray):
        records = np.frombuffer(records, dtype=np.uint8)
    if crc and crc32(records) != crc:  # 0: not computed (bags of older writers)
        raise BagError(
            f"{p}: the MCAP chunk at byte {at} fails its CRC "
            f"(stored {crc:08x}, computed {crc32(records):08x}): the file is corrupt"
        )
    start = min(chunk.message_index_offsets.values())
    index = view[start : start + chunk.message_index_length]
    entries = {}
    pos = 0
    while pos + 15 <= len(index):
        op, length, channel, nbytes = struct.unpack_from("<BQHI", index, pos)
        if op == 0x07 and channel in cid and nbytes:
            pairs = np.frombuffer(index, dtype="<u8", count=nbytes // 8, offset=pos + 15)
            entries[cid[channel]] = pairs[1::2].astype(np.int64)  # (log time, offset) pairs
        pos += 9 + length
    return records, entries


def _assemble(
    parts, enc: StepEncoder, sizes, m: int, n: int, step_period_ns: int, p
) -> dict | None:
    """The fields of every topic's messages, in log-time order; None: a message is not of the
    template's size (the bag is read message by message)."""
    out: dict = {"labels": enc.names, "header": enc.array_header, "arrays": {}}
    for topic in STEP_TOPICS:
        rec = {f: np.concatenate([part[f] for part in parts[topic]]) for f in parts[topic][0]}
        if np.any(rec["len"] != sizes[topic] + 22):  # after channel, sequence and two times
            return None
        logs = rec["log"]
        if len(logs) > 1 and not np.all(logs[1:] > logs[:-1]):
            order = np.argsort(logs, kind="stable")
            rec = {f: v[order] for f, v in rec.items()}
        if topic in (REWARDS_TOPIC, LAMBDA_TOPIC):  # placed by their steps (_place_arrays)
            names = [f"v{i}" for i in range(m)] + (["run", "step"] if enc.array_header else [])
            out["arrays"][topic] = np.stack([rec[c] for c in names], axis=1)
            continue
        # the k-th pose (in log-time order) is global step k; actions are placed by step
        if topic == POSE_TOPIC and len(logs) != n:
            raise BagError(f"{p}: {topic} has {len(logs)} messages, not {n}")
        out["states" if topic == POSE_TOPIC else "actions"] = np.stack([rec["x"], rec["y"]], 1)
        stamp = rec["sec"].astype(np.int64) * 1_000_000_000 + rec["nanosec"]
        steps = np.rint(stamp / step_period_ns).astype(np.int64)
        out["pose_steps" if topic == POSE_TOPIC else "action_steps"] = steps
    return out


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
        for name, fmt in (("x", "<f8"), ("y", "<f8"), ("sec", "<i4"), ("nanosec", "<u4")):
            fields[name] = (fmt, 31 + off[name])
    else:
        for name in [f"v{i}" for i in range(m)] + (["run", "step"] if enc.array_header else []):
            fields[name] = ("<f8", 31 + off[name])
    return np.dtype(
        {
            "names": list(fields),
            "formats": [f for f, _ in fields.values()],
            "offsets": [o for _, o in fields.values()],
            "itemsize": 31 + len(enc.templates[topic][0]),
        }
    )


def _records(buf: np.ndarray, at: np.ndarray, dtype: np.dtype) -> dict[str, np.ndarray]:
    """``dtype``'s fields of the records starting at byte offsets ``at`` of ``buf``, a column
    each: one strided copy per field where the records are evenly spaced (whole steps, as every
    writer here leaves them), else gathered row by row. A record shorter than the template's is
    caught later by its length field; one running past the buffer is a corrupt index."""
    k = len(at)
    if k == 0 or int(at[-1]) + dtype.itemsize > len(buf) or int(at.min()) < 0:
        raise ValueError("a message index entry points outside its chunk")
    stride = int(at[1] - at[0]) if k > 1 else dtype.itemsize
    if stride >= dtype.itemsize and np.array_equal(at, at[0] + stride * np.arange(k)):
        view = np.ndarray((k,), dtype=dtype, buffer=buf, offset=int(at[0]), strides=(stride,))
    else:
        view = buf[at[:, None] + np.arange(dtype.itemsize)].view(dtype).reshape(k)
    return {name: view[name].copy() for name in dtype.names}
