"""Shared fixtures: the colcon install for graph tests, policy files, and two hosts made of
network namespaces."""

import contextlib
import os
import random
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session", autouse=True)
def ros_home(tmp_path_factory):
    """Nodes keep their files (logs, the dual updater's saved states) under the session's own
    ``ROS_HOME``, not the user's ``~/.ros``."""
    home = tmp_path_factory.mktemp("ros_home")
    old = os.environ.get("ROS_HOME")
    os.environ["ROS_HOME"] = str(home)
    yield home
    if old is None:
        os.environ.pop("ROS_HOME", None)
    else:
        os.environ["ROS_HOME"] = old


@pytest.fixture(scope="session", autouse=True)
def graph_key(tmp_path_factory):
    """Every graph the tests start by hand authenticates its step messages with one session
    key (``$ACRL_KEY_FILE``, as a user exports it); launchers make their own unless it is set."""
    from acrl_sim.auth import KEY_ENV, new_key_file

    folder = tmp_path_factory.mktemp("key")
    folder.chmod(0o700)
    key = new_key_file(folder / "graph.key")
    old = os.environ.get(KEY_ENV)
    os.environ[KEY_ENV] = str(key)
    yield key
    if old is None:
        os.environ.pop(KEY_ENV, None)
    else:
        os.environ[KEY_ENV] = old


@pytest.fixture(scope="session", autouse=True)
def loopback_dds():
    """In-process participants (monitors, recorders) use the graph's DDS settings, as a
    launcher's do (acrl_sim.launch.loopback_here); without an install there are none."""
    from acrl_sim.launch import LaunchError, loopback_here

    with contextlib.suppress(LaunchError):
        loopback_here()


@pytest.fixture(scope="session")
def installed():
    """The node executables must be found through the ament index (as ``ros2 run`` does)."""
    from acrl_sim.launch import LaunchError, find_executable

    try:
        for pkg, exe in [
            ("acrl_sim", "sim_node"),
            ("dual_updater", "dual_updater_node"),
            ("acrl_policy", "policy_node"),
        ]:
            find_executable(pkg, exe)
    except LaunchError as exc:
        pytest.fail(f"{exc}; run the tests with ./run.sh test")
    return ROOT / "install"


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)


@pytest.fixture
def two_hosts():
    """Namespaces ``(a, b)`` joined by a veth pair, 10.231.7.1/24 in a and .2 in b. Where
    namespaces cannot be made (not root, no ``ip``), the test is skipped and says why. Traffic
    stays inside the namespaces, and they are removed afterwards."""
    tag = os.getpid() % 100_000
    a, b = f"acrl-{tag}-a", f"acrl-{tag}-b"
    va, vb = f"acrl{tag}a", f"acrl{tag}b"
    steps = [
        ("netns", "add", a),
        ("netns", "add", b),
        ("link", "add", va, "type", "veth", "peer", "name", vb),
        ("link", "set", va, "netns", a),
        ("link", "set", vb, "netns", b),
        ("-n", a, "addr", "add", "10.231.7.1/24", "dev", va),
        ("-n", b, "addr", "add", "10.231.7.2/24", "dev", vb),
        ("-n", a, "link", "set", va, "up"),
        ("-n", b, "link", "set", vb, "up"),
        ("-n", a, "link", "set", "lo", "up"),
        ("-n", b, "link", "set", "lo", "up"),
    ]
    why = None
    if shutil.which("ip") is None:
        why = "no ip command (iproute2)"
    elif os.geteuid() != 0:
        why = "not root: network namespaces need CAP_SYS_ADMIN"
    try:
        for step in steps if why is None else []:
            r = _ip(*step)
            if r.returncode:
                why = f"ip {' '.join(step)}: {r.stderr.strip()}"
                break
        if why is not None:
            print(f"skipped: {why}")
            pytest.skip(f"network namespaces unavailable here: {why}")
        yield a, b
    finally:
        for ns in (a, b):  # deleting a namespace deletes its end of the veth, and so the pair
            _ip("netns", "del", ns)


@pytest.fixture
def domain_id():
    """A ROS_DOMAIN_ID of the test's own in 100..199 (fixed ids 200+ are used by test_bags)."""
    return random.Random(os.getpid() * 1000 + random.randrange(1000)).randrange(100, 200)


@pytest.fixture(scope="session")
def random_expert(tmp_path_factory):
    from acrl_policy.policy_file import save_policy
    from acrl_policy.untrained import random_policy

    return save_policy(
        random_policy(["red", "blue"], expert=True, seed=7),
        tmp_path_factory.mktemp("pol") / "random_expert.json",
    )


@pytest.fixture(scope="session")
def random_distilled(tmp_path_factory):
    from acrl_policy.policy_file import save_policy
    from acrl_policy.untrained import random_policy

    return save_policy(
        random_policy(["red", "blue"], expert=False, seed=8),
        tmp_path_factory.mktemp("pol") / "random_distilled.json",
    )


def replay_into_policy_node(bag_path, policy_file, domain: int, topics: str, steps: int):
    """Play ``bag_path``'s ``topics`` in lock-step into a fresh deterministic policy node and
    return what the node answered (the monitor's arrays)."""
    import subprocess

    from acrl_sim.launch import NodeProcess, find_executable, graph_env, ros_args, wait_until
    from acrl_sim.monitor import GraphMonitor
    from acrl_sim.world import TaskConfig

    env = graph_env(domain)
    monitor = GraphMonitor(TaskConfig().region_names, domain_id=domain)
    policy = NodeProcess(
        "acrl_policy",
        "policy_node",
        {"policy_file": str(policy_file), "deterministic": True, "wait_action_subscribers": 2},
        env=env,
    )
    try:
        cmd = [
            str(find_executable("acrl_sim", "play")),
            *ros_args(
                {"bag": str(bag_path), "lockstep": True, "wait_subscribers": 2, "topics": topics}
            ),
        ]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        assert wait_until(lambda: monitor.counts()["actions"] >= steps, 10)
    finally:
        policy.stop()
        rec = monitor.snapshot()
        monitor.close()
    return rec.arrays()


def self_closing_recorder(output, steps: int, env, log_path):
    """A recorder into ``output`` that closes the bag and exits by itself once it holds
    ``steps`` steps (and lambda_0 .. lambda_steps): a test then waits for it
    (:func:`wait_closed`), never stops it while it may still be catching up."""
    from acrl_sim.launch import NodeProcess

    params = {"output": str(output), "exit_after_steps": steps}
    return NodeProcess("acrl_sim", "record", params, env=env, log_path=log_path)


def wait_closed(rec, timeout: float = 60.0) -> None:
    """Wait for a :func:`self_closing_recorder` to exit 0; if it does not, stop it cleanly (its
    close logs what it holds of each topic) and fail with its log."""
    from acrl_sim.launch import wait_until

    closed = wait_until(lambda: rec.poll() is not None, timeout, poll=0.1)
    rec.stop()
    assert closed and rec.poll() == 0, rec.log_tail()
