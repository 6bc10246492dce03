"""The dual updater's state on disk, one file per run, rewritten in place after every step.

A dual updater killed with ``kill -9`` and started again finds the state of the run under way
(the run identity is the file name) and goes on from it exactly. A record is one ``pwrite`` of
a few dozen bytes at offset 0 of the file, so a killed process leaves either the previous
record or the new one, never a mix; its CRC-32 catches any other damage. No ROS imports.

Record: ``magic "ACRLDUAL"``, run (u64), next step (u64), m (u32), lambda (m f64),
accumulated rewards (m f64), CRC-32 of everything before it (u32).
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import numpy as np

MAGIC = b"ACRLDUAL"


class StateFileError(ValueError):
    """A state file that cannot be used; the text names the file and the problem."""


def default_dir() -> Path:
    """``$ROS_HOME/acrl/dual_updater`` (``~/.ros`` without ROS_HOME), as ROS keeps its logs."""
    home = os.environ.get("ROS_HOME") or os.path.join(os.path.expanduser("~"), ".ros")
    return Path(home) / "acrl" / "dual_updater"


class StateFile:
    """The state file of run ``run`` in ``folder``."""

    def __init__(self, folder: str | Path, run: int) -> None:
        self.path = Path(folder) / f"{run}.state"
        self.run = run
        self._fd: int | None = None

    def load(self, m: int) -> tuple[int, np.ndarray, np.ndarray] | None:
        """``(next_step, lambda, accumulated)`` saved for this run, None if there is no file."""
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return None
        size = 8 + 8 + 8 + 4 + 16 * m + 4
        if len(raw) != size or raw[:8] != MAGIC:
            raise StateFileError(f"{self.path}: not a dual updater state of {m} regions")
        (crc,) = struct.unpack_from("<I", raw, size - 4)
        if zlib.crc32(raw[: size - 4]) != crc:
            raise StateFileError(f"{self.path}: fails its CRC (damaged)")
        run, step, mm = struct.unpack_from("<QQI", raw, 8)
        if run != self.run or mm != m:
            raise StateFileError(f"{self.path}: holds run {run} of {mm} regions")
        values = np.frombuffer(raw, dtype="<f8", count=2 * m, offset=28)
        return int(step), values[:m].copy(), values[m:].copy()

    def save(self, next_step: int, lambdas: np.ndarray, accumulated: np.ndarray) -> None:
        if self._fd is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o644)
        m = len(lambdas)
        body = (
            MAGIC
            + struct.pack("<QQI", self.run, next_step, m)
            + np.concatenate([lambdas, accumulated]).astype("<f8").tobytes()
        )
        os.pwrite(self._fd, body + struct.pack("<I", zlib.crc32(body)), 0)

    def remove(self) -> None:
        self.close()
        self.path.unlink(missing_ok=True)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
