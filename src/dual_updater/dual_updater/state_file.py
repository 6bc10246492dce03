"""The dual updater's state on disk, one file per run, rewritten in place after every step.

A dual updater killed with ``kill -9`` and started again finds the state of the run under way
(the run identity is the file name) and goes on from it exactly. A record is one ``pwrite`` of
a few dozen bytes at offset 0 of the file, so a killed process leaves either the previous
record or the new one, never a mix; its CRC-32 catches any other damage. No ROS imports.

The run's identity is public (every rewards message carries it), so the files are guarded
against another local user: the folder is made 0700 and must be ours and not a symlink, a
file is created 0600 and opened with ``O_NOFOLLOW`` (a planted symlink is refused, never
followed), and a restored record must hold finite values with lambda >= 0. Each refusal is a
:class:`StateFileError` naming the file and the reason. The CRC is no MAC; in a graph with a key
(:mod:`acrl_sim.auth`) each record also carries an HMAC-SHA256 under that key, so a record
that someone without the key wrote (or one of another graph) is refused.

Record: ``magic "ACRLDUAL"``, run (u64), next step (u64), m (u32), lambda (m f64),
accumulated rewards (m f64), CRC-32 of everything before it (u32), and with a key the MAC of
everything before it (32 bytes).
"""

from __future__ import annotations

import errno
import hmac
import os
import stat
import struct
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

MAGIC = b"ACRLDUAL"


class StateFileError(ValueError):
    """A state file that cannot be used; the text names the file and the problem."""


def default_dir() -> Path:
    """``$ROS_HOME/acrl/dual_updater`` (``~/.ros`` without ROS_HOME), as ROS keeps its logs."""
    home = os.environ.get("ROS_HOME") or os.path.join(os.path.expanduser("~"), ".ros")
    return Path(home) / "acrl" / "dual_updater"


def secure_dir(folder: Path) -> None:
    """Make ``folder`` (0700) if it is missing; refuse one that is a symlink, not ours, or
    writable by others (a folder of ours with looser modes is tightened to 0700)."""
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    st = os.lstat(folder)
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise StateFileError(f"{folder}: not a directory (a symlink is refused)")
    if st.st_uid != os.getuid():
        raise StateFileError(f"{folder}: owned by uid {st.st_uid}, not by us ({os.getuid()})")
    if st.st_mode & 0o077:
        os.chmod(folder, 0o700)


def _check_fd(fd: int, path: Path) -> None:
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        raise StateFileError(f"{path}: not a regular file")
    if st.st_uid != os.getuid():
        raise StateFileError(f"{path}: owned by uid {st.st_uid}, not by us ({os.getuid()})")


def _open(path: Path, flags: int, mode: int = 0o600) -> int:
    try:
        return os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:  # the last component is a symlink
            raise StateFileError(f"{path}: a symlink (refused, not followed)") from None
        raise


class StateFile:
    """The state file of run ``run`` in ``folder``."""

    def __init__(
        self, folder: str | Path, run: int, mac: Callable[[bytes], bytes] | None = None
    ) -> None:
        """``mac``: the graph key's MAC of a record (``Authenticator.mac``), None without one."""
        self.path = Path(folder) / f"{run}.state"
        self.run = run
        self.mac = mac
        self._fd: int | None = None

    def load(self, m: int) -> tuple[int, np.ndarray, np.ndarray] | None:
        """``(next_step, lambda, accumulated)`` saved for this run, None if there is no file."""
        try:
            fd = _open(self.path, os.O_RDONLY)
        except FileNotFoundError:
            return None
        try:
            _check_fd(fd, self.path)
            raw = os.read(fd, 1 << 16)
        finally:
            os.close(fd)
        size = 8 + 8 + 8 + 4 + 16 * m + 4
        mac_size = 32 if self.mac is not None else 0
        if raw[:8] != MAGIC or len(raw) not in (size, size + 32):
            raise StateFileError(f"{self.path}: not a dual updater state of {m} regions")
        if len(raw) != size + mac_size:
            raise StateFileError(
                f"{self.path}: "
                + ("has no MAC of the graph's key" if mac_size else "carries a MAC (pass key_file)")
            )
        if mac_size and not hmac.compare_digest(self.mac(raw[:size]), raw[size:]):
            raise StateFileError(f"{self.path}: fails its MAC (not written with the graph's key)")
        (crc,) = struct.unpack_from("<I", raw, size - 4)
        if zlib.crc32(raw[: size - 4]) != crc:
            raise StateFileError(f"{self.path}: fails its CRC (damaged)")
        run, step, mm = struct.unpack_from("<QQI", raw, 8)
        if run != self.run or mm != m:
            raise StateFileError(f"{self.path}: holds run {run} of {mm} regions")
        values = np.frombuffer(raw, dtype="<f8", count=2 * m, offset=28)
        lam, acc = values[:m].copy(), values[m:].copy()
        if not (np.isfinite(values).all() and (lam >= 0).all()):
            raise StateFileError(
                f"{self.path}: lambda {lam.tolist()} / accumulated {acc.tolist()} are not finite "
                "with lambda >= 0"
            )
        return int(step), lam, acc

    def save(self, next_step: int, lambdas: np.ndarray, accumulated: np.ndarray) -> None:
        if self._fd is None:
            secure_dir(self.path.parent)
            fd = _open(self.path, os.O_WRONLY | os.O_CREAT)
            try:
                _check_fd(fd, self.path)
                os.fchmod(fd, 0o600)  # a file an older version made 0644
            except BaseException:
                os.close(fd)
                raise
            self._fd = fd
        m = len(lambdas)
        body = (
            MAGIC
            + struct.pack("<QQI", self.run, next_step, m)
            + np.concatenate([lambdas, accumulated]).astype("<f8").tobytes()
        )
        record = body + struct.pack("<I", zlib.crc32(body))
        if self.mac is not None:
            record += self.mac(record)
        os.pwrite(self._fd, record, 0)

    def remove(self) -> None:
        self.close()
        self.path.unlink(missing_ok=True)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
