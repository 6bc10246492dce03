"""reindex: make a bag readable again after its recorder was killed (SIGKILL, power loss).

A killed recorder leaves an MCAP file with its complete chunks but no summary, no footer and no
``metadata.yaml``; the chunk it was filling (at most 1 MiB) is lost. This scans the file record
by record, keeps every message of the complete chunks (stopping at a truncated record; lz4 and
zstd chunks are decompressed and the new bag is written with the same codec), trims
to the last step that has all four step topics, and writes a new bag in the same place. The
original folder is kept beside it as ``BAG.orig`` (nothing is deleted).

    ros2run acrl_sim reindex out/run1
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
from collections import defaultdict
from pathlib import Path

import yaml
from isal.isal_zlib import crc32  # the CRC-32 of zlib, as the bag writer computes it

from acrl_sim import bag
from acrl_sim.bag.codecs import CHOICE_OF, CodecError, decompress

MAGIC = b"\x89MCAP0\r\n"


class _Cursor:
    def __init__(self, data: bytes | memoryview, pos: int = 0) -> None:
        self.data, self.pos = data, pos

    def take(self, fmt: str):
        vals = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += struct.calcsize(fmt)
        return vals if len(vals) > 1 else vals[0]

    def string(self) -> str:
        n = self.take("<I")
        s = bytes(self.data[self.pos : self.pos + n]).decode()
        self.pos += n
        return s


def scan_mcap(path: Path) -> tuple[dict[int, str], list[tuple[int, int, bytes]], bool, str]:
    """Channels ``{id: topic}`` and messages ``(channel, log_time, data)`` of the complete
    chunks of an MCAP file (compressed ones decompressed); the flag says whether the file ended
    in a truncated record; last, the chunks' compression (``--compression``'s name)."""
    data = memoryview(path.read_bytes())
    if bytes(data[:8]) != MAGIC:
        raise bag.BagError(f"{path}: not an MCAP file")
    channels: dict[int, str] = {}
    messages: list[tuple[int, int, bytes]] = []
    pos, truncated = 8, False
    codecs: set[str] = set()
    while pos < len(data):
        if pos + 9 > len(data):
            truncated = True
            break
        op, length = struct.unpack_from("<BQ", data, pos)
        body = pos + 9
        if body + length > len(data):
            truncated = True
            break
        if op == 0x06:  # chunk
            c = _Cursor(data, body)
            _, _, uncompressed, crc = c.take("<QQQI")
            compression = c.string()
            codecs.add(compression)
            size = c.take("<Q")
            try:
                records = decompress(compression, data[c.pos : c.pos + size], uncompressed)
            except CodecError as exc:
                raise bag.BagError(
                    f"{path}: the MCAP chunk at byte {pos} does not decompress ({exc}): corrupt"
                ) from None
            if crc and crc32(records) != crc:  # 0: not computed
                raise bag.BagError(f"{path}: the MCAP chunk at byte {pos} fails its CRC: corrupt")
            _scan_records(records, channels, messages)
        elif op in (0x02, 0x0F):  # footer / data end: the file was complete
            break
        pos = body + length
    if len(codecs) > 1:
        raise bag.BagError(f"{path}: chunks of several compressions {sorted(codecs)}")
    return channels, messages, truncated, CHOICE_OF[codecs.pop()] if codecs else "none"


def _scan_records(records, channels, messages) -> None:
    pos = 0
    while pos + 9 <= len(records):
        op, length = struct.unpack_from("<BQ", records, pos)
        body = pos + 9
        if op == 0x04:  # channel
            c = _Cursor(records, body)
            cid = c.take("<H")
            c.take("<H")
            channels[cid] = c.string()
        elif op == 0x05:  # message
            cid, _, log_time, _ = struct.unpack_from("<HIQQ", records, body)
            messages.append((cid, log_time, bytes(records[body + 22 : body + length])))
        pos = body + length


def recorded_custom_data(folder: Path) -> dict[str, str]:
    """The provenance (``custom_data``) of the bag's ``metadata.yaml`` or, for a recorder
    killed before it wrote one, of its ``acrl_provenance.json``: kept through the recovery, so
    a recovered bag meets the same kind and task checks."""
    meta = folder / "metadata.yaml"
    if not meta.exists():
        sidecar = folder / bag.PROVENANCE_SIDECAR
        if not sidecar.exists():
            return {}
        try:
            info = json.loads(sidecar.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise bag.BagError(f"{sidecar}: unreadable ({exc})") from None
        return {str(k): str(v) for k, v in info.items()}
    try:
        info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
    except (yaml.YAMLError, KeyError, TypeError) as exc:
        raise bag.BagError(f"{meta}: unreadable ({exc}); its provenance would be lost") from None
    return {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}


def reindex(path: str | Path, storage: str = "mcap") -> dict[str, int]:
    """Rewrite the bag folder ``path`` from the complete chunks of its MCAP file."""
    folder = Path(path)
    files = sorted(folder.glob("*.mcap"))
    if not files:
        raise bag.BagError(f"{folder}: no .mcap file to recover")
    channels, messages, truncated, compression = scan_mcap(files[0])
    by_topic: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    for cid, log_time, raw in messages:
        by_topic[channels[cid]].append((log_time, raw))
    step_topics = [bag.POSE_TOPIC, bag.REWARDS_TOPIC, bag.LAMBDA_TOPIC, bag.ACTION_TOPIC]
    n = min(len(by_topic.get(t, [])) for t in step_topics)
    keep_until = n * bag.DEFAULT_STEP_PERIOD_NS  # log times of steps < n
    orig = folder.with_name(folder.name + ".orig")
    if orig.exists():
        raise bag.BagError(f"{orig}: exists already; move it away first")
    custom = recorded_custom_data(folder)
    folder.rename(orig)
    writer = bag.BagWriter(folder, storage, custom_data=custom, compression=compression)
    out = sorted(
        (t, topic, raw)
        for topic, msgs in by_topic.items()
        for t, raw in msgs
        if t < keep_until and topic in bag.SCHEMA
    )
    for t, topic, raw in out:
        writer.write_raw(topic, t, raw)
    writer.close()
    return {"steps": n, "messages": len(out), "truncated_tail": int(truncated)}


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Recover a bag whose recorder was killed.")
    ap.add_argument("bag")
    args = ap.parse_args(argv)
    try:
        rep = reindex(args.bag)
    except (bag.BagError, OSError) as exc:
        sys.exit(f"reindex: error: {exc}")
    print(
        f"{args.bag}: recovered {rep['steps']} complete steps ({rep['messages']} messages); "
        f"original kept as {args.bag.rstrip('/')}.orig"
    )


if __name__ == "__main__":
    main()
