"""MCAP chunk compression: the codecs a bag written here may use, by the names MCAP gives them.

A chunk's records are compressed as one LZ4 frame (``lz4``) or one Zstandard frame (``zstd``),
or stored as they are (MCAP's empty name); the CRC-32 in the chunk is over the records before
compression. LZ4 comes from the wheel rosbags' reader already needs (``lz4``); Zstandard from
``zstandard`` (python-zstandard), not from the ``backports.zstd`` that rosbags brings: that one
holds the GIL while it decompresses, so two threads decompress no faster than one (1,161 and
1,109 MiB/s of 1-MiB chunks here), where python-zstandard releases it (1,424 and 2,558 MiB/s).
That is what lets :mod:`acrl_sim.bag.fast_mcap` decompress chunks on threads. The frames are
standard Zstandard frames either way: rosbags reads ours, and we read rosbags'.
"""

from __future__ import annotations

from collections.abc import Callable

import lz4.frame
import zstandard

#: the ``--compression`` choices: what the user names -> MCAP's name for the chunk
COMPRESSIONS = {"none": "", "lz4": "lz4", "zstd": "zstd"}
#: MCAP's name for a chunk's compression -> the ``--compression`` choice
CHOICE_OF = {mcap: name for name, mcap in COMPRESSIONS.items()}
#: the default: lz4 wrote 10M transitions fastest here in one process, in 0.39x the bytes, and
#: read them at 0.86-0.93x the speed of uncompressed chunks (``bench/bags.py``, docs/bags.md)
DEFAULT_COMPRESSION = "lz4"
#: zstd's level: on a thesis demo bag, 1 compresses 1.3x as fast as zstd's default 3 for 4 %
#: more bytes
ZSTD_LEVEL = 1


class CodecError(ValueError):
    """A codec we do not know, or a chunk that does not decompress to what its record says."""


def compressor(name: str) -> Callable[[bytes | memoryview], bytes]:
    """The function that compresses a chunk's records for the codec ``name`` (a key of
    :data:`COMPRESSIONS` or an MCAP name)."""
    mcap = COMPRESSIONS.get(name, name)
    if mcap == "":
        return lambda data: data  # stored as they are, no copy
    if mcap == "lz4":
        return lz4.frame.compress
    if mcap == "zstd":  # one compressor per writer: a writer compresses on one thread
        return zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
    raise CodecError(f"compression {name!r} is not one of {sorted(COMPRESSIONS)}")


def decompress(mcap: str, data: bytes | memoryview, size: int) -> bytes | memoryview:
    """A chunk's records from its stored bytes, checked to be ``size`` bytes long; any
    failure of the codec is a :class:`CodecError`."""
    if mcap not in CHOICE_OF:
        raise CodecError(f"chunk compression {mcap!r} is not lz4 or zstd")
    try:
        if mcap == "":
            out = data
        elif mcap == "lz4":
            out = lz4.frame.decompress(data)
        else:  # a decompressor per chunk: one is not to be shared by threads
            out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    except Exception as exc:  # noqa: BLE001 - lz4 and zstd raise their own kinds
        raise CodecError(f"{mcap}: {exc}") from None
    if len(out) != size:
        raise CodecError(f"decompressed to {len(out)} bytes, the chunk says {size}")
    return out
