"""The live graph across two hosts, made on this machine: two network namespaces joined by a
veth pair (the ``two_hosts`` fixture of conftest.py). sim_node runs on one "host",
dual_updater_node, policy_node and the recorder on the other, and DDS discovers them over that
subnet. The recorded run equals the one-host run step for step."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from acrl_sim import bag
from acrl_sim.launch import NodeProcess, graph_env, wait_until
from gail_trainer.pipeline.run_graph import run_graph

pytestmark = pytest.mark.graph


def test_the_graph_across_two_hosts_equals_the_one_host_run(
    installed, random_expert, two_hosts, tmp_path
):
    a, b = two_hosts
    steps, seed = 400, 4
    run_graph(random_expert, steps, seed=seed, deterministic=True, record_bag=tmp_path / "one")
    # what a two-host deployment sets: one domain id, discovery over the subnet
    env = graph_env(
        None, {"ROS_DOMAIN_ID": "77", "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, hosts=True
    )
    on_b = ["ip", "netns", "exec", b]
    logs = tmp_path / "logs"
    nodes = [
        NodeProcess(
            "acrl_sim",
            "record",
            {"output": str(tmp_path / "two"), "exit_after_steps": steps, "expect_lambda": True},
            env=env,
            log_path=logs / "record.log",
            prefix=on_b,
        ),
        NodeProcess(
            "dual_updater",
            "dual_updater_node",
            {"wait_lambda_subscribers": 2},  # the policy and the recorder
            env=env,
            log_path=logs / "dual.log",
            prefix=on_b,
        ),
        NodeProcess(
            "acrl_policy",
            "policy_node",
            {
                "policy_file": str(random_expert),
                "seed": seed,
                "deterministic": True,
                "wait_action_subscribers": 2,  # the sim (other host) and the recorder
            },
            env=env,
            log_path=logs / "policy.log",
            prefix=on_b,
        ),
    ]
    sim = NodeProcess(
        "acrl_sim",
        "sim_node",
        {
            "max_steps": steps,
            "seed": seed,
            "wait_pose_subscribers": 2,
            "wait_reward_subscribers": 2,
            "wait_action_publishers": 1,
        },
        env=env,
        log_path=logs / "sim.log",
        prefix=["ip", "netns", "exec", a],
    )
    try:
        assert wait_until(lambda: sim.poll() is not None, 180, poll=0.1), sim.log_tail()
        assert sim.poll() == 0, sim.log_tail()
        assert wait_until(lambda: nodes[0].poll() is not None, 60, poll=0.1), nodes[0].log_tail()
    finally:
        for node in [sim, *nodes]:
            node.stop()
    one, two = bag.read_bag(tmp_path / "one", 2), bag.read_bag(tmp_path / "two", 2)
    assert len(two) == len(one) == steps
    np.testing.assert_array_equal(two.states, one.states)
    np.testing.assert_array_equal(two.actions, one.actions)
    np.testing.assert_array_equal(two.lambdas, one.lambdas)
    np.testing.assert_array_equal(two.rewards, one.rewards)


def _graph_on(ns: str, env: dict, policy, logs) -> list[NodeProcess]:
    """The three nodes of a graph that runs until stopped, inside namespace ``ns``."""
    on = ["ip", "netns", "exec", ns]
    return [
        NodeProcess(
            "dual_updater",
            "dual_updater_node",
            {"save_state": False},
            env=env,
            log_path=logs / "dual.log",
            prefix=on,
        ),
        NodeProcess(
            "acrl_policy",
            "policy_node",
            {"policy_file": str(policy), "deterministic": True},
            env=env,
            log_path=logs / "policy.log",
            prefix=on,
        ),
        NodeProcess("acrl_sim", "sim_node", {}, env=env, log_path=logs / "sim.log", prefix=on),
    ]


def _peer_hears(two_hosts, env: dict, policy, logs, domain: int) -> dict:
    """What a peer on host b that names host a in ROS_STATIC_PEERS gets of a graph on a."""
    a, b = two_hosts
    nodes = _graph_on(a, env, policy, logs)
    peer_env = graph_env(
        None,
        {
            "ROS_DOMAIN_ID": str(domain),
            "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
            "ROS_STATIC_PEERS": "10.231.7.1",
        },
        hosts=True,
    )
    try:
        assert wait_until(lambda: "graph matched" in nodes[-1].log_tail(50), 60), nodes[
            -1
        ].log_tail()
        peer = subprocess.run(
            [
                "ip",
                "netns",
                "exec",
                b,
                sys.executable,
                str(Path(__file__).with_name("netns_peer.py")),
                "12",
            ],
            env=peer_env,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert peer.returncode == 0, peer.stderr[-2000:]
        assert all(n.poll() is None for n in nodes), nodes[-1].log_tail()  # it ran throughout
    finally:
        for n in reversed(nodes):
            n.stop()
    return json.loads(peer.stdout.strip().splitlines()[-1])


def test_a_peer_on_another_host_gets_nothing_of_a_default_graph(
    installed, random_expert, two_hosts, domain_id, tmp_path
):
    """The graph's default DDS (acrl_sim/config/fastdds_loopback.xml) binds 127.0.0.1 only: a
    peer on another host that names the graph's address in ROS_STATIC_PEERS receives no
    message and no graph reader matches its writer. Under ROS_AUTOMATIC_DISCOVERY_RANGE=
    LOCALHOST, the old default, the same peer reads the run."""
    old = graph_env(domain_id, {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}, hosts=True)
    leaked = _peer_hears(two_hosts, old, random_expert, tmp_path / "old", domain_id)
    assert sum(leaked["received"].values()) > 0, leaked  # the check can fail
    kept = _peer_hears(two_hosts, graph_env(domain_id), random_expert, tmp_path / "new", domain_id)
    print(f"peer on another host: LOCALHOST {leaked}, loopback profile {kept}")
    assert kept == {"received": dict.fromkeys(leaked["received"], 0), "action_readers_matched": 0}
