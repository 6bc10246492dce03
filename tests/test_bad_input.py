"""Bad input: running nodes log, count and drop it and the graph carries on; bad files exit."""

import math
import subprocess
from pathlib import Path

import numpy as np
import pytest

from acrl_policy.policy_file import save_policy
from acrl_policy.untrained import random_policy
from acrl_sim import interfaces as itf
from acrl_sim.launch import find_executable, graph_env, ros_args, wait_until
from acrl_sim.world import TaskConfig, World
from dual_updater.dual import dual_trajectory
from gail_trainer.pipeline.run_graph import run_graph

PERIOD_NS = 100_000_000  # the graph's default step_period

pytestmark = pytest.mark.graph


def inject_bad_messages(monitor):
    node = monitor.node
    pubs = {
        "action": node.create_publisher(itf.Vector3Stamped, itf.ACTION_TOPIC, itf.STEP_QOS),
        "lambda": node.create_publisher(itf.StepValues, itf.LAMBDA_TOPIC, itf.STEP_QOS),
        "pose": node.create_publisher(itf.PoseStamped, itf.POSE_TOPIC, itf.STEP_QOS),
        "rewards": node.create_publisher(
            itf.StepValues, itf.CONSTRAINT_REWARDS_TOPIC, itf.STEP_QOS
        ),
    }
    assert wait_until(lambda: all(p.get_subscription_count() >= 2 for p in pubs.values()), 30.0)
    monitor.release_start()  # the sim was held (hold_start): the writers match before step 0
    assert wait_until(lambda: monitor.counts()["poses"] >= 100, 30.0), "graph did not start"
    t0 = itf.step_stamp(0, 100_000_000)
    pubs["action"].publish(itf.make_action(math.nan, 0.0, t0))
    pubs["action"].publish(itf.make_action(0.0, 0.0, t0))
    pubs["action"].publish(itf.make_action(1.0, 0.0, t0))  # valid, but answers step 0: stale
    pubs["lambda"].publish(itf.make_values([1.0, 2.0, 3.0], ["a", "b", "c"], 1, 0, PERIOD_NS))
    pubs["lambda"].publish(itf.make_values([math.inf, 0.0], ["red", "blue"], 1, 0, PERIOD_NS))
    pose = itf.make_pose(0.0, 0.0, t0)
    pose.pose.position.x = math.nan
    pubs["pose"].publish(pose)
    pubs["rewards"].publish(itf.make_values([1.0], ["red"], 1, 0, PERIOD_NS))


def test_bad_messages_are_dropped_counted_and_the_graph_carries_on(
    installed, random_expert, domain_id, tmp_path
):
    """With authentication off (a graph with a foreign driver), the nodes' own checks of the
    contract are what stands: malformed messages of the current run are dropped and counted.
    (With it on they are dropped before, unauthenticated: tests/test_attacks.py.)"""
    steps = 1500
    run = run_graph(
        random_expert,
        steps,
        seed=3,
        domain_id=domain_id,
        log_dir=tmp_path,
        monitor_hook=inject_bad_messages,
        hold_start=True,
        authenticate=False,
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
    from test_policy_file import pickled_zip, with_weights

    three = save_policy(random_policy(["a", "b", "c"]), tmp_path / "three.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    zipped = with_weights(
        save_policy(random_policy(["a", "b"]), tmp_path / "z.json"), pickled_zip()
    )
    cases = [
        ({"policy_file": str(zipped)}, "z.json: weights z.npz: member"),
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


# -- GAIL inputs: one-line errors, non-zero exits, nothing written ----------------------------


def _cli(module, *args):
    import sys

    return subprocess.run(
        [sys.executable, "-m", module, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def small_demos(tmp_path_factory, random_expert_module):
    from acrl_policy.policy_file import load_policy
    from gail_trainer.expert.generate_demos import generate_demos

    out = tmp_path_factory.mktemp("demos") / "demos"
    generate_demos(load_policy(random_expert_module, 2), TaskConfig(), out, 4, 50, seed=0)
    return out


@pytest.fixture(scope="module")
def random_expert_module(tmp_path_factory):
    return save_policy(
        random_policy(["red", "blue"], expert=True, seed=7),
        tmp_path_factory.mktemp("pol") / "expert.json",
    )


def _one_line_error(proc, message):
    assert proc.returncode != 0, proc.stdout
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "error:" in lines[0] and message in lines[0], proc.stderr


def _train_gail(demos, out, *args):
    return _cli("gail_trainer.distill.train_distilled", "--demos", demos, "--out", out, *args)


def test_train_gail_refuses_demos_of_a_different_task(small_demos, tmp_path):
    cfg = tmp_path / "task.yaml"
    from acrl_sim.world import load_task_config

    text = Path(load_task_config(None).source).read_text()
    cfg.write_text(text.replace("[2.5, 7.5]", "[3.0, 7.0]"))
    assert cfg.read_text() != text
    out = tmp_path / "pi.json"
    _one_line_error(_train_gail(small_demos, out, "--task-config", cfg), "different task config")
    assert not out.exists()


def test_train_gail_refuses_an_empty_bag_and_a_missing_one(tmp_path):
    from acrl_sim import bag

    empty = tmp_path / "empty"
    with bag.BagWriter(empty):
        pass
    out = tmp_path / "pi.json"
    _one_line_error(
        _cli("gail_trainer.distill.train_distilled", "--demos", empty, "--out", out), "no poses"
    )
    _one_line_error(
        _cli("gail_trainer.distill.train_distilled", "--demos", tmp_path / "nope", "--out", out),
        "not a readable rosbag2 folder",
    )
    assert not out.exists()


@pytest.mark.parametrize(
    "setting, message",
    [
        (
            "lr_knots=[[500, 1.0e-3], [300, 1.0e-4]]",
            "lr_knots [[500, 0.001], [300, 0.0001]]: steps",
        ),
        ("gamma_knots=[[100, 1.5]]", "gamma_knots [[100, 1.5]]: steps must increase"),
        ("disc_sees_time=true", "disc_sees_time: the learner's episodes must be the demos' runs"),
        ("confirm_repeats=-1", "confirm_repeats: -1 is negative"),
        ("stop_margin=-0.01", "stop_margin: -0.01 is negative"),
        ("actor_step=newton", "actor_step 'newton': expected adam or natural"),
        ("critic_sees_lambda=true", "critic_sees_lambda: the critic reads the tiles"),
    ],
)
def test_train_gail_refuses_settings_its_types_cannot_catch(
    small_demos, tmp_path, setting, message
):
    # a schedule that goes back; a time-aware D with episodes (1000) unlike the demos' runs (50);
    # a negative count of confirming evaluations or stop margin; an unknown actor step; a tile
    # critic with lambda
    out = tmp_path / "pi.json"
    _one_line_error(_train_gail(small_demos, out, "--set", setting), message)
    assert not out.exists()


def test_train_gail_refuses_an_init_policy_that_does_not_fit(
    small_demos, random_expert, random_distilled, tmp_path
):
    # an expert; a pi(s) of another architecture; a missing file; BC beside it (default profile)
    out = tmp_path / "pi.json"
    for profile, init, message in [
        ("polish", random_expert, "the expert policy is not a memoryless pi(s)"),
        ("polish", random_distilled, "this learner's actor is"),
        ("polish", tmp_path / "none.json", "init_policy: "),
        ("default", random_distilled, "it replaces the BC warm start"),
    ]:
        proc = _train_gail(small_demos, out, "--profile", profile, "--set", f"init_policy={init}")
        _one_line_error(proc, message)
    assert not out.exists()


def test_train_gail_refuses_a_bag_recorded_from_a_distilled_policy(random_distilled, tmp_path):
    from acrl_policy.policy_file import load_policy
    from acrl_sim import bag
    from gail_trainer.report.evaluation import rollout

    task = TaskConfig()
    ro = rollout(load_policy(random_distilled, 2), task, 1, 50, seed=0, keep_actions=True)
    enc = bag.StepEncoder(task.region_names)
    msgs = enc.encode(
        np.arange(50),
        ro.states[:, 0],
        ro.actions[:, 0],
        ro.rewards[:, 0].astype(np.float64),
        ro.lambdas[:, 0],
    )
    path = tmp_path / "distilled_run"
    with bag.BagWriter(path, custom_data={"acrl.policy_kind": "distilled"}) as w:
        w.write_steps(msgs, 0)
    out = tmp_path / "pi.json"
    proc = _cli("gail_trainer.distill.train_distilled", "--demos", path, "--out", out)
    _one_line_error(proc, "needs expert demonstrations")
    assert not out.exists()


def test_policy_kind_mismatches_are_refused(random_expert, random_distilled, tmp_path):
    # a distilled file where an expert is required (demos), and the reverse (the swap)
    proc = _cli(
        "gail_trainer.expert.generate_demos", "--policy", random_distilled, "--out", tmp_path / "d"
    )
    _one_line_error(proc, "demos need an expert")
    assert not (tmp_path / "d").exists()
    proc = _cli(
        "gail_trainer.pipeline.run_graph",
        "--policy",
        random_expert,
        "--steps",
        10,
        "--expect",
        "distilled",
    )
    _one_line_error(proc, "but distilled is required")
    proc = _cli(
        "gail_trainer.pipeline.run_graph",
        "--policy",
        random_distilled,
        "--steps",
        10,
        "--expect",
        "expert",
    )
    _one_line_error(proc, "but expert is required")


def rewrite_bag(src, dst, change):
    """``src`` (a generated demo bag) written again to ``dst`` with its provenance, after
    ``change(arrays)`` edited the arrays in place."""
    from acrl_sim import bag

    tr = bag.read_bag(src, 2)
    arrays = {
        "states": tr.states.copy(),
        "actions": tr.actions.copy(),
        "lambdas": tr.lambdas.copy(),
    }
    arrays["rewards"] = tr.rewards.copy()
    change(arrays)
    enc = bag.StepEncoder(TaskConfig().region_names)
    msgs = enc.encode(
        tr.step, arrays["states"], arrays["actions"], arrays["rewards"], arrays["lambdas"]
    )
    with bag.BagWriter(dst, custom_data=tr.custom_data) as w:
        w.write_steps(msgs, 0)
    return dst


@pytest.mark.parametrize(
    "name, change, message",
    [
        (
            "flipped",
            lambda a: a["lambdas"].__setitem__(slice(60, 160), -a["lambdas"][60:160]),
            r"/acrl/lambda: negative multiplier at run 1 step \d+",
        ),
        (
            "shifted",
            lambda a: a["lambdas"].__setitem__((137, 0), a["lambdas"][137, 0] + 0.5),
            "/acrl/lambda: not Algorithm 2 on the recorded rewards at run 2 step 37",
        ),
        (
            "nan",
            lambda a: a["actions"].__setitem__((75, 1), np.nan),
            "/acrl/action: non-finite value at run 1 step 25",
        ),
        (
            "long",
            lambda a: a["actions"].__setitem__(90, a["actions"][90] * 1.5),
            "/acrl/action: action not of unit length at run 1 step 40",
        ),
        (
            "outside",
            lambda a: a["states"].__setitem__((120, 0), 10.5),
            r"/acrl/pose: state outside the square \[0, 10\]\^2 at run 2 step 20",
        ),
    ],
)
def test_finding_3_values_a_trainer_relies_on_are_checked(
    small_demos, tmp_path, name, change, message
):
    """Before: a demo bag with 100 lambda values' signs flipped was read and trained on."""
    from gail_trainer.distill.demos import DemoError, load_demos

    load_demos([str(small_demos)], TaskConfig())  # the untouched bag is accepted
    bad = rewrite_bag(small_demos, tmp_path / name, change)
    with pytest.raises(DemoError, match=f"{name}: {message}"):
        load_demos([str(bad)], TaskConfig())
    out = tmp_path / "pi.json"
    proc = _cli("gail_trainer.distill.train_distilled", "--demos", bad, "--out", out)
    _one_line_error(proc, "/acrl/")
    assert not out.exists()
