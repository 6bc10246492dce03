"""Bad input: running nodes log, count and drop it and the graph carries on; bad files exit."""

import math
import subprocess

import numpy as np
import pytest

from acrl_policy.policy_file import random_policy, save_policy
from acrl_sim import interfaces as itf
from acrl_sim.launch import find_executable, graph_env, ros_args, wait_until
from acrl_sim.world import TaskConfig, World
from dual_updater.dual import dual_trajectory
from gail_trainer.run_graph import run_graph

pytestmark = pytest.mark.graph


def inject_bad_messages(monitor):
    node = monitor.node
    pubs = {
        "action": node.create_publisher(itf.Vector3Stamped, itf.ACTION_TOPIC, itf.STEP_QOS),
        "lambda": node.create_publisher(itf.Float64MultiArray, itf.LAMBDA_TOPIC, itf.STEP_QOS),
        "pose": node.create_publisher(itf.PoseStamped, itf.POSE_TOPIC, itf.STEP_QOS),
        "rewards": node.create_publisher(
            itf.Float64MultiArray, itf.CONSTRAINT_REWARDS_TOPIC, itf.STEP_QOS
        ),
    }
    assert wait_until(lambda: monitor.counts()["poses"] >= 100, 30.0), "graph did not start"
    assert wait_until(lambda: all(p.get_subscription_count() >= 2 for p in pubs.values()), 10.0)
    t0 = itf.step_stamp(0, 100_000_000)
    pubs["action"].publish(itf.make_action(math.nan, 0.0, t0))
    pubs["action"].publish(itf.make_action(0.0, 0.0, t0))
    pubs["action"].publish(itf.make_action(1.0, 0.0, t0))  # valid, but answers step 0: stale
    pubs["lambda"].publish(itf.make_array([1.0, 2.0, 3.0], ["a", "b", "c"]))
    pubs["lambda"].publish(itf.make_array([math.inf, 0.0], ["red", "blue"]))
    pose = itf.make_pose(0.0, 0.0, t0)
    pose.pose.position.x = math.nan
    pubs["pose"].publish(pose)
    pubs["rewards"].publish(itf.make_array([1.0], ["red"]))


def test_bad_messages_are_dropped_counted_and_the_graph_carries_on(
    installed, random_expert, domain_id, tmp_path
):
    steps = 1500
    run = run_graph(
        random_expert,
        steps,
        seed=3,
        domain_id=domain_id,
        log_dir=tmp_path,
        monitor_hook=inject_bad_messages,
    )
    diag = run.recording.diagnostics
    assert diag["sim_node"]["dropped_action"] >= 3
    assert diag["policy_node"]["dropped_lambda"] == 2
    assert diag["policy_node"]["dropped_pose"] == 1
    assert diag["dual_updater_node"]["dropped_rewards"] == 1
    # ... and the run is still exact: every step once, dynamics and lambda right
    a = run.recording.arrays()
    assert a["pose_steps"].tolist() == list(range(steps))
    assert diag["sim_node"]["actions"] == steps
    world = World(TaskConfig())
    np.testing.assert_allclose(
        world.step(a["poses"][:-1], a["actions"][:-1]), a["poses"][1:], atol=1e-12
    )
    np.testing.assert_allclose(
        a["lambdas"][:steps], dual_trajectory(a["rewards"], [0.4, 0.4]), atol=1e-12
    )
    assert "dropped action message" in (tmp_path / "sim_node.log").read_text()


def run_node(pkg, exe, params, timeout=30):
    cmd = [str(find_executable(pkg, exe)), *ros_args(params)]
    return subprocess.run(cmd, env=graph_env(231), capture_output=True, text=True, timeout=timeout)


def test_policy_node_exits_with_one_line_error_for_bad_files(installed, tmp_path):
    three = save_policy(random_policy(["a", "b", "c"]), tmp_path / "three.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    cases = [
        ({}, "policy_file is required"),
        ({"policy_file": str(tmp_path / "missing.json")}, "missing.json: cannot read"),
        ({"policy_file": str(bad)}, "bad.json: not a policy JSON"),
        ({"policy_file": str(three)}, "three.json: policy is for 3 region(s)"),
    ]
    for params, message in cases:
        proc = run_node("acrl_policy", "policy_node", params)
        assert proc.returncode == 2, proc.stderr
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert lines[-1].startswith("error: ") and message in lines[-1], proc.stderr


def test_sim_node_exits_for_a_bad_task_config(installed, tmp_path):
    cfg = tmp_path / "task.yaml"
    cfg.write_text("world:\n  sise: 3\n")
    proc = run_node("acrl_sim", "sim_node", {"task_config": str(cfg)})
    assert proc.returncode == 2
    assert "task.yaml: world: unknown key(s) sise" in proc.stderr.strip().splitlines()[-1]
