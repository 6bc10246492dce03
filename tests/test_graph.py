"""The live lock-step graph: three node processes over real DDS on an isolated domain."""

import numpy as np
import pytest

from acrl_sim.world import TaskConfig, World
from dual_updater.dual import DualDynamics, dual_trajectory
from gail_trainer.pipeline.run_graph import run_graph

PERIOD_NS = 100_000_000  # the graph's default step_period

pytestmark = pytest.mark.graph


def test_three_processes_obey_the_dynamics_and_the_dual_update(
    installed, random_expert, domain_id, tmp_path
):
    steps = 600
    run = run_graph(random_expert, steps, seed=11, domain_id=domain_id, log_dir=tmp_path)
    a = run.recording.arrays()
    # every step exactly once, in order: no gap, no duplicate
    assert a["pose_steps"].tolist() == list(range(steps))
    assert a["action_steps"].tolist() == list(range(steps))
    # lambda_0 .. lambda_T: one per step, and the multiplier after the last step's rewards
    assert len(a["rewards"]) == steps and len(a["lambdas"]) == steps + 1
    # s' = clip(s + 0.5 a) with the published unit actions
    world = World(TaskConfig())
    np.testing.assert_allclose(np.linalg.norm(a["actions"], axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(
        world.step(a["poses"][:-1], a["actions"][:-1]), a["poses"][1:], atol=1e-12
    )
    np.testing.assert_array_equal(a["rewards"], world.constraint_rewards(a["poses"]))
    # lambda published by the dual updater == Algorithm 2 recomputed offline from the rewards
    offline = dual_trajectory(a["rewards"], [0.4, 0.4], eta=0.1, epoch=1)
    np.testing.assert_allclose(a["lambdas"][:steps], offline, atol=1e-12)
    dual = DualDynamics([0.4, 0.4])
    for r in a["rewards"]:
        dual.step(r)
    np.testing.assert_allclose(a["lambdas"][steps], dual.lambdas, atol=1e-12)
    assert run.summary["lambda_final"] == pytest.approx(dual.lambdas.tolist())
    assert run.summary["time_fraction"] == pytest.approx(a["rewards"].mean(axis=0).tolist())


def test_same_seed_same_run(installed, random_expert, domain_id):
    r1 = run_graph(random_expert, 200, seed=5, domain_id=domain_id).recording.arrays()
    r2 = run_graph(random_expert, 200, seed=5, domain_id=domain_id).recording.arrays()
    np.testing.assert_array_equal(r1["poses"], r2["poses"])
    np.testing.assert_array_equal(r1["lambdas"], r2["lambdas"])


def test_distilled_policy_runs_on_the_same_topics_without_lambda(
    installed, random_distilled, domain_id
):
    run = run_graph(random_distilled, 300, seed=2, domain_id=domain_id)
    a = run.recording.arrays()
    assert a["action_steps"].tolist() == list(range(300))
    world = World(TaskConfig())
    np.testing.assert_allclose(
        world.step(a["poses"][:-1], a["actions"][:-1]), a["poses"][1:], atol=1e-12
    )
    # the dual updater keeps running for monitoring
    assert run.summary["check"]["max_lambda_error"] == 0.0


def test_free_running_mode_steps_at_its_rate_with_the_latest_action(
    installed, random_expert, domain_id
):
    steps = 600  # 4 s: the policy may match a moment late (the sim holds still until then)
    run = run_graph(
        random_expert,
        steps,
        seed=4,
        domain_id=domain_id,
        sim_params={"mode": "free_running", "rate_hz": 150.0},
    )
    a = run.recording.arrays()
    assert a["pose_steps"].tolist() == list(range(steps))
    moves = np.linalg.norm(np.diff(a["poses"], axis=0), axis=1)
    assert np.all(moves <= 0.5 + 1e-9) and moves.max() > 0.49  # unit steps (or holding still)
    assert run.steps_per_s < 150.0 * 1.2  # paced by the timer, not by the lock-step loop
    diag = run.recording.diagnostics["sim_node"]
    assert diag.get("steps_without_fresh_action", 0) < steps


def test_sim_publishes_regions_agent_and_path_for_rviz(
    installed, random_expert, domain_id, tmp_path
):
    from acrl_sim import interfaces as itf
    from acrl_sim.launch import wait_until

    got: dict[str, list] = {"regions": [], "path": [], "agent": []}

    def watch(monitor):
        node = monitor.node
        node.create_subscription(
            itf.MarkerArray, itf.REGIONS_TOPIC, got["regions"].append, itf.LATCHED_QOS
        )
        node.create_subscription(itf.Path, itf.PATH_TOPIC, got["path"].append, itf.VIZ_QOS)
        node.create_subscription(
            itf.Marker, itf.AGENT_MARKER_TOPIC, got["agent"].append, itf.VIZ_QOS
        )
        assert wait_until(lambda: got["regions"] and len(got["path"]) >= 2, 30.0), got

    sim_params = {"viz_rate_hz": 20.0, "path_length": 50, "mode": "free_running", "rate_hz": 200.0}
    run = run_graph(
        random_expert,
        1500,
        seed=4,
        domain_id=domain_id,
        log_dir=tmp_path,
        monitor_hook=watch,
        sim_params=sim_params,
    )
    task = TaskConfig()
    markers = got["regions"][0].markers  # subscribed after the sim published: latched
    discs = [m for m in markers if m.ns == "regions"]
    assert [(m.pose.position.x, m.pose.position.y) for m in discs] == [
        tuple(r.center) for r in task.regions
    ]
    assert all(m.scale.x == 4.0 and m.header.frame_id == "map" for m in discs)
    poses = run.recording.arrays()["poses"]
    path = got["path"][-1]
    assert path.header.frame_id == "map" and 1 <= len(path.poses) <= 50
    xy = np.array([[p.pose.position.x, p.pose.position.y] for p in path.poses])
    # the path is a stretch of the trajectory the sim published, in order
    k = int(np.flatnonzero(np.abs(poses - xy[0]).sum(axis=1) < 1e-9)[0])
    np.testing.assert_allclose(poses[k : k + len(xy)], xy, atol=1e-12)
    assert got["agent"][-1].ns == "agent"


def test_the_monitor_files_arrays_by_run_and_step_not_by_arrival(domain_id):
    """CI once saw a graph complete while its monitor kept 0 of 500 rewards and lambdas (the
    poses and actions all there). The monitor took its run from the first array and each
    array only if it was the next step, so one array of another run first, or one step out
    of order, rejected every later one. Now arrays are filed by run and step."""
    from acrl_sim import interfaces as itf
    from acrl_sim.monitor import GraphMonitor

    names = ["red", "blue"]
    ours, other = 11, 12
    monitor = GraphMonitor(
        TaskConfig().region_names, domain_id=domain_id
    )  # nothing runs in this domain
    try:
        # another run's transient-local history (steps 1000..), then ours out of order
        for k in range(1000, 1010):
            monitor._lambda(itf.make_values([1.0, 2.0], names, other, k, PERIOD_NS))
        for k in (1, 0, 2, 0):  # the second 0 is a re-send
            monitor._rewards(itf.make_values([float(k), 0.0], names, ours, k, PERIOD_NS))
        for k in (0, 2):
            monitor._lambda(itf.make_values([0.1 * k, 0.0], names, ours, k, PERIOD_NS))
        monitor._lambda(
            itf.make_values([-1.0, 0.0], names, ours, 1, PERIOD_NS)
        )  # negative: refused
        assert monitor.counts()["rewards"] == 3 and monitor.counts()["lambdas"] == 1
        monitor._lambda(itf.make_values([0.1, 0.0], names, ours, 1, PERIOD_NS))
        assert monitor.run == ours
        rec = monitor.snapshot()
        assert rec.rewards == [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]
        assert rec.lambdas == [[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]
        assert monitor.rejected == {"rewards_repeated": 1, "lambda": 1}
    finally:
        monitor.close()
