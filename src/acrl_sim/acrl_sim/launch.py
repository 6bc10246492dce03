"""Finding and starting node executables without ros2cli or launch (absent from the wheels).

* :func:`find_executable` resolves ``<pkg> <exe>`` the way ``ros2 run`` does: through the ament
  index on ``AMENT_PREFIX_PATH`` to ``<prefix>/lib/<pkg>/<exe>``.
* :class:`NodeProcess` starts one as a child process with ``--ros-args``, logs to a file, and
  stops it with SIGINT (then SIGKILL).
* :func:`graph_env` is the environment for an isolated graph: a ``ROS_DOMAIN_ID`` of its own and
  DDS on loopback only (:func:`loopback_env`). It keeps ``LD_LIBRARY_PATH``: the ROS wheels'
  bootstrapper sets it once and marks the environment, so a child must inherit both or it
  cannot load rcl.

**Loopback by default.** ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` is no boundary with
Jazzy's Fast DDS: it turns multicast off and adds 127.0.0.1 as a peer, but the UDP sockets
bind 0.0.0.0, and an inherited ``ROS_STATIC_PEERS`` is still honoured, so a peer on another host
that names this one joins the graph. :func:`loopback_env` instead points Fast DDS at the shipped
profile ``acrl_sim/config/fastdds_loopback.xml`` (shared memory and UDPv4 allowed on 127.0.0.1
only, unicast discovery to 127.0.0.1) with ``ROS_AUTOMATIC_DISCOVERY_RANGE=SYSTEM_DEFAULT``, so
rmw_fastrtps applies the profile unchanged, and clears the inherited peers. Across hosts is an
explicit choice: ``graph_env(hosts=True)`` and ``ros2run --hosts`` keep the shell's DDS settings.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import IO, Any

from acrl_sim.auth import KEY_ENV, load_key, new_key_file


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


#: what makes Fast DDS reach beyond this host, cleared by :func:`loopback_env`
HOST_VARIABLES = (
    "ROS_STATIC_PEERS",
    "ROS_LOCALHOST_ONLY",
    "ROS_DISCOVERY_SERVER",
    "FASTDDS_BUILTIN_TRANSPORTS",
    "FASTDDS_DEFAULT_PROFILES_FILE",
)


def share_file(package: str, relative: str) -> Path:
    """``<prefix>/share/<package>/<relative>`` for the first prefix that has the package."""
    for prefix in [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]:
        path = Path(prefix, "share", package, relative)
        if path.is_file():
            return path
    raise LaunchError(
        f"{package}/{relative} not found on AMENT_PREFIX_PATH "
        "(build with colcon and source install/setup.bash, or use ./run.sh)"
    )


def loopback_env(env: dict[str, str]) -> dict[str, str]:
    """``env`` with DDS on loopback only (see the module): the shipped Fast DDS profile, the
    discovery range left to it, the inherited peers and transports cleared."""
    for key in HOST_VARIABLES:
        env.pop(key, None)
    env["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(
        share_file("acrl_sim", "config/fastdds_loopback.xml")
    )
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "SYSTEM_DEFAULT"
    return env


def loopback_here() -> None:
    """Put this process's own DDS on loopback (:func:`loopback_env` on ``os.environ``), for the
    participants a launcher makes in-process (its monitor, its recorder). Fast DDS reads its
    profile file once, when the process makes its first participant: call this before."""
    loopback_env(os.environ)  # type: ignore[arg-type]


def graph_key(folder: str | os.PathLike) -> str:
    """The graph's key file (:mod:`acrl_sim.auth`): ``$ACRL_KEY_FILE`` when it is set (a graph
    across hosts shares one, like the Ray token), else a new one in ``folder`` (which must be
    private to us: a fresh ``tempfile.mkdtemp`` is 0700)."""
    shared = os.environ.get(KEY_ENV, "")
    if shared:
        load_key(shared)  # refused in one line now, not in every node
        return shared
    return str(new_key_file(Path(folder) / "graph.key"))


def graph_env(
    domain_id: int | None = None,
    extra: dict[str, str] | None = None,
    hosts: bool = False,
    key_file: str | None = None,
) -> dict[str, str]:
    """A copy of this environment for child nodes, optionally on its own ``ROS_DOMAIN_ID``; DDS
    on loopback only unless ``hosts`` (then the DDS settings are this environment's and
    ``extra``'s, as a multi-host deployment sets them); ``key_file``: the graph's key, which
    the nodes read from ``$ACRL_KEY_FILE``."""
    env = dict(os.environ)
    if key_file is not None:
        env[KEY_ENV] = str(key_file)
    if env.get("_ROS_WHEELS_BOOTSTRAP_COMPLETE") and not env.get("LD_LIBRARY_PATH"):
        env.pop("_ROS_WHEELS_BOOTSTRAP_COMPLETE")  # let the child bootstrap itself again
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    if not hosts:
        loopback_env(env)
    elif env.get("FASTRTPS_DEFAULT_PROFILES_FILE", "").endswith("fastdds_loopback.xml"):
        env.pop("FASTRTPS_DEFAULT_PROFILES_FILE")  # inherited from a loopback launcher
        env.pop("ROS_AUTOMATIC_DISCOVERY_RANGE", None)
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
    hosts = bool(argv) and argv[0] == "--hosts"
    argv = argv[1:] if hosts else argv
    if len(argv) < 2 or argv[0] in ("-h", "--help"):
        print(
            "usage: ros2run [--hosts] <package> <executable> [--ros-args ...]\n"
            "  DDS stays on this host (loopback) unless --hosts: then the shell's "
            "ROS_AUTOMATIC_DISCOVERY_RANGE, ROS_STATIC_PEERS, ... apply",
            file=sys.stderr,
        )
        sys.exit(2)
    try:
        exe = find_executable(argv[0], argv[1])
        env = graph_env(hosts=hosts)
    except LaunchError as exc:
        print(f"ros2run: {exc}", file=sys.stderr)
        sys.exit(1)
    os.execve(str(exe), [str(exe), *argv[2:]], env)
