"""The fast MCAP reader: uncompressed chunks decoded as numpy arrays, every chunk's CRC and
every step checked. It is the one place that depends on rosbags' internals (its MCAP storage's
chunk index); any bag it cannot take (sqlite3, compressed chunks, variable-size messages)
returns None and is read message by message."""

from __future__ import annotations

import struct

import numpy as np
from isal.isal_zlib import crc32  # the CRC-32 of zlib, 5x faster here (ISA-L)

from acrl_sim.bag.schema import (
    ACTION_TOPIC,
    CHUNK_CRC_AT,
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


def read_fast(reader, topics, n, m, step_period_ns, p) -> dict | None:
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
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {t: [] for t in STEP_TOPICS}
    enc = None
    names: list[str] = []
    for f, chunk, cid in _chunks(storages):
        f.seek(chunk.chunk_start_offset)
        rec = f.read(chunk.chunk_length)
        comp_len = struct.unpack_from("<I", rec, 9 + 28)[0]
        buf = np.frombuffer(rec, dtype=np.uint8, offset=9 + 28 + 4 + comp_len + 8)
        crc = struct.unpack_from("<I", rec, CHUNK_CRC_AT)[0]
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
            if set(first) != set(STEP_TOPICS):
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
            names = region_names(lam0.layout.dim[0].label) if lam0.layout.dim else []
            if len(names) != m:
                return None
            enc = StepEncoder(names, pose0.header.frame_id, array_header=header == 2)
            sizes = {t: len(enc.templates[t][0]) for t in STEP_TOPICS}
            if any(len(first[t]) != sizes[t] for t in STEP_TOPICS):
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
    for topic in STEP_TOPICS:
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
        cid = {ch.id: ch.topic for ch in mcap.channels.values() if ch.topic in STEP_TOPICS}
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
