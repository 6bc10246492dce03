"""Finding and starting node executables without ros2cli or launch (absent from the wheels).

* :func:`find_executable` resolves ``<pkg> <exe>`` the way ``ros2 run`` does: through the ament
  index on ``AMENT_PREFIX_PATH`` to ``<prefix>/lib/<pkg>/<exe>``.
* :class:`NodeProcess` starts one as a child process with ``--ros-args``, logs to a file, and
  stops it with SIGINT (then SIGKILL).
* :func:`graph_env` is the environment for an isolated graph: a ``ROS_DOMAIN_ID`` of its own and
  discovery on localhost only. It keeps ``LD_LIBRARY_PATH``: the ROS wheels' bootstrapper sets it
  once and marks the environment, so a child must inherit both or it cannot load rcl.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any


class LaunchError(RuntimeError):
    pass


def find_executable(package: str, executable: str) -> Path:
    """``<prefix>/lib/<package>/<executable>`` for the first prefix that has the package."""
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    for prefix in prefixes:
        marker = Path(prefix, "share", "ament_index", "resource_index", "packages", package)
        if marker.is_file():
            exe = Path(prefix, "lib", package, executable)
            if exe.is_file() and os.access(exe, os.X_OK):
                return exe
            raise LaunchError(f"package {package!r} (in {prefix}) has no executable {executable!r}")
    raise LaunchError(
        f"package {package!r} not found on AMENT_PREFIX_PATH "
        "(build with colcon and source install/setup.bash, or use ./run.sh)"
    )


def graph_env(domain_id: int | None = None, extra: dict[str, str] | None = None) -> dict[str, str]:
    """A copy of this environment for child nodes, optionally on its own ``ROS_DOMAIN_ID``."""
    env = dict(os.environ)
    if env.get("_ROS_WHEELS_BOOTSTRAP_COMPLETE") and not env.get("LD_LIBRARY_PATH"):
        env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE")  # let the child bootstrap itself again
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
        env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.update(extra or {})
    return env


def ros_args(
    params: dict[str, Any] | None = None, params_files: list[str] | None = None
) -> list[str]:
    """``--ros-args --params-file F ... -p k:=v ...`` (parameters override the files)."""
    args = ["--ros-args"]
    for f in params_files or []:
        args += ["--params-file", str(f)]
    for k, v in (params or {}).items():
        if isinstance(v, bool):
            v = "true" if v else "false"
        elif v == "":
            v = "''"  # YAML for the empty string; rcl rejects a bare 'k:='
        args += ["-p", f"{k}:={v}"]
    return args


class NodeProcess:
    """One node executable running as a child process."""

    def __init__(
        self,
        package: str,
        executable: str,
        params: dict[str, Any] | None = None,
        params_files: list[str] | None = None,
        env: dict[str, str] | None = None,
        log_path: str | os.PathLike | None = None,
        prefix: list[str] | None = None,
    ) -> None:
        """``prefix``: a command that execs the node, e.g. ``["ip", "netns", "exec", NS]`` to
        run it on another (virtual) host; signals still reach the node."""
        self.name = f"{package}/{executable}"
        self.cmd = [
            *(prefix or []),
            str(find_executable(package, executable)),
            *ros_args(params, params_files),
        ]
        self.log_path = Path(log_path) if log_path else None
        self._log: IO[bytes] | int = subprocess.DEVNULL
        if self.log_path:
            self.log_path.parent.mkdir(parents=True, exist_ok=True)
            self._log = open(self.log_path, "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            self.cmd, env=env or graph_env(), stdout=self._log, stderr=subprocess.STDOUT
        )

    def poll(self) -> int | None:
        return self.proc.poll()

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def stop(self, timeout: float = 5.0) -> int:
        """SIGINT (a clean shutdown), SIGKILL after ``timeout``; returns the exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if not isinstance(self._log, int):
            self._log.close()
        return self.proc.returncode

    def log_tail(self, lines: int = 20) -> str:
        if not self.log_path or not self.log_path.exists():
            return ""
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])


def wait_until(predicate, timeout: float, poll: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(poll)
    return predicate()


def ros2run_main(argv: list[str] | None = None) -> None:
    """``ros2run <package> <executable> [args...]``: what ``ros2 run`` does, for this machine."""
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) < 2 or argv[0] in ("-h", "--help"):
        print("usage: ros2run <package> <executable> [--ros-args ...]", file=sys.stderr)
        sys.exit(2)
    try:
        exe = find_executable(argv[0], argv[1])
    except LaunchError as exc:
        print(f"ros2run: {exc}", file=sys.stderr)
        sys.exit(1)
    os.execve(str(exe), [str(exe), *argv[2:]], graph_env())
