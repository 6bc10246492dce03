"""The task pipeline: task policy files, Algorithm 2 evaluation with the objective, the job end to
end on the example task (by ``module:Class``), and the diff_drive graph over DDS processes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from acrl_policy.policy_file import PolicyFileError, save_policy
from acrl_policy.task_policy import load_task_policy, make_task_policy
from acrl_sim.tasks.diff_drive import DiffDriveTask
from acrl_sim.tasks.registry import load_task
from dual_updater.dual import DualDynamics
from gail_trainer.task_pipeline.evaluate import evaluate, rollout

ROOT = Path(__file__).resolve().parent.parent


#: every policy a task job writes: the three learners and the two lambda-free distillers
POLICIES = {"expert", "primal_dual", "unconstrained", "recurrent", "memoryless"}


def random_task_policy(task, kind="expert", seed=0, hidden=16, head=0):
    """A task policy with random weights (no training): an MLP expert / memoryless, a GRU
    (with ``head`` > 0, a tanh layer over [memory, features] before the mean), or integrator
    units and an MLP (``integrator``, a recurrent policy)."""
    rng = np.random.default_rng(seed)
    k = len(task.feature_names) + (task.num_constraints if kind == "expert" else 0)
    a = task.action_dim
    if kind == "recurrent":
        w = {
            "gru.weight_ih": rng.normal(0, 0.3, (3 * hidden, k)),
            "gru.weight_hh": rng.normal(0, 0.3, (3 * hidden, hidden)),
            "gru.bias_ih": rng.normal(0, 0.1, 3 * hidden),
            "gru.bias_hh": np.zeros(3 * hidden),
            "mu.weight": rng.normal(0, 0.5, (a, hidden)),
            "mu.bias": np.zeros(a),
        }
        if head:
            w["head.weight"] = rng.normal(0, 0.3, (head, hidden + k))
            w["head.bias"] = np.zeros(head)
            w["mu.weight"] = rng.normal(0, 0.5, (a, head))
        arch = {
            "type": "gaussian_gru",
            "activation": "tanh",
            "hidden_size": hidden,
            "obs_dim": k,
            "head_hidden": head,
        }
    elif kind == "integrator":  # integrator units (lambda-like memory) and an MLP head
        m = task.num_constraints
        w = {
            "memory.weight_hh": np.eye(m),
            "memory.weight_ih": rng.normal(0, 0.05, (m, k)),
            "memory.bias": rng.normal(0, 0.01, m),
            "hidden.0.weight": rng.normal(0, 0.5, (hidden, k + m)),
            "hidden.0.bias": np.zeros(hidden),
            "mu.weight": rng.normal(0, 0.5, (a, hidden)),
            "mu.bias": np.zeros(a),
        }
        arch = {
            "type": "integrator_mlp",
            "activation": "relu",
            "memory_size": m,
            "obs_dim": k,
            "hidden": [hidden],
        }
    else:
        w = {
            "hidden.0.weight": rng.normal(0, 0.5, (hidden, k)),
            "hidden.0.bias": np.zeros(hidden),
            "mu.weight": rng.normal(0, 0.5, (a, hidden)),
            "mu.bias": np.zeros(a),
            "log_std.weight": np.zeros((a, hidden)),
            "log_std.bias": np.full(a, -1.0),
        }
        arch = {
            "type": "squashed_gaussian_mlp",
            "activation": "relu",
            "hidden": [hidden],
            "obs_dim": k,
        }
    named = {"memoryless": "distilled", "integrator": "recurrent"}
    return make_task_policy(named.get(kind, kind), task, arch, w)


def test_task_policy_round_trip_and_refusals(tmp_path):
    task = DiffDriveTask()
    kinds = (("expert", 0), ("memoryless", 0), ("recurrent", 0), ("recurrent", 8))
    for kind, head in (*kinds, ("integrator", 0)):
        pol = random_task_policy(task, kind, head=head)
        path = save_policy(pol, tmp_path / f"{kind}.json")
        back = load_task_policy(path, task)
        f = task.features(task.reset(np.random.default_rng(0), 5))
        lam = np.ones((5, 2)) if kind == "expert" else None
        m1, m2 = pol.initial_memory(5), back.initial_memory(5)
        a1 = pol.act(f, lam, None, True, memory=m1)
        np.testing.assert_allclose(
            a1, back.act(f, lam, None, True, memory=m2), atol=1e-5
        )  # float32
        assert (a1 >= task.action_low).all() and (a1 <= task.action_high).all()
    other = DiffDriveTask.from_config({"world": {"v_max": 0.5}})
    with pytest.raises(PolicyFileError, match="made for another task"):
        load_task_policy(tmp_path / "expert.json", other)
    moved = DiffDriveTask.from_config({"requirements": [0.3, 0.99]})  # requirements may differ
    load_task_policy(tmp_path / "expert.json", moved)
    with pytest.raises(PolicyFileError, match="policy is for 2 region"):
        load_task_policy(
            tmp_path / "expert.json",
            load_task("regions", None).__class__(
                load_task("regions", None).world_config.__class__(
                    regions=load_task("regions", None).world_config.regions[:1]
                )
            ),
        )
    # a thesis-pipeline policy file is not a task policy
    from acrl_policy.untrained import random_policy

    thesis = save_policy(random_policy(["dock", "safe"], expert=True), tmp_path / "thesis.json")
    with pytest.raises(PolicyFileError, match="not a task policy"):
        load_task_policy(thesis, task)


def test_evaluation_is_algorithm_2_with_the_objective():
    task = DiffDriveTask()
    pol = random_task_policy(task, "expert", seed=1)
    ro = rollout(pol, task, runs=6, steps=200, seed=4, deterministic=True)
    # replayed by hand: the task's functions and the dual dynamics on c + margin
    sim = task.make_sim(6, 4)
    dual = DualDynamics(task.requirements + task.spec.margin, task.spec.eta, task.spec.epoch, 6)
    for t in range(200):
        np.testing.assert_array_equal(ro.states[t], sim.states.astype(np.float32))
        np.testing.assert_allclose(ro.lambdas[t], dual.lambdas, rtol=1e-6)
        a = pol.act(task.features(sim.states), dual.lambdas.copy(), None, True)
        s = sim.states.copy()
        s2, r0, r = sim.step(a)
        np.testing.assert_array_equal(r, task.constraint_rewards(s, a, s2))
        np.testing.assert_allclose(ro.objective[t], r0)
        dual.step(r)
    summary, _ = evaluate(pol, task, "expert", runs=6, steps=200, seed=4, deterministic=True)
    np.testing.assert_allclose(summary["objective"]["mean"], ro.objective.mean(), rtol=1e-12)
    assert summary["criterion"]["worst"] == {"dock": 0.19, "safe": 0.98}
    assert summary["meets_criterion"] == (summary["margin"] >= 0)


def test_the_example_task_by_module_class_end_to_end(tmp_path):
    """The third task, written only against the API, through the whole job in one command."""
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT / "examples"), os.environ.get("PYTHONPATH", "")]),
    }
    cmd = [
        sys.executable,
        "-m",
        "gail_trainer.pipeline.main_job",
        "--task",
        "pendulum_budget:PendulumBudgetTask",
        "--profile",
        "tiny",
        "--out",
        str(tmp_path),
        "--set",
        "graph_steps=0",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = tmp_path / "pendulum_budget-tiny"
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["policies"]) == POLICIES
    for name, s in summary["policies"].items():
        assert set(s["regions"]) == {"budget"} and np.isfinite(s["objective"]["mean"])
        assert (s["criterion"] is None) == (name == "unconstrained")
        assert s["runs"] == 8 and s["steps"] == 1000
    task = load_task("pendulum_budget:PendulumBudgetTask")
    for name in ("expert", "recurrent", "memoryless", "primal_dual", "unconstrained"):
        load_task_policy(out / f"{name}.json", task)
    report = (out / "report.md").read_text()
    assert "| A-CRL expert |" in report and "upright mean / worst" in report
    assert (out / "series_expert.png").stat().st_size > 0 and not (out / "top_view.png").exists()
    # a second run is resumed stage by stage
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert again.returncode == 0 and again.stdout.count("up to date") == 10, again.stdout


@pytest.mark.graph
def test_diff_drive_graph_over_dds_is_the_offline_core_step_by_step(installed, tmp_path):
    from gail_trainer.task_pipeline.graph import run_task_graph

    task = DiffDriveTask()
    results = {}
    # the policy node's one parameter swaps them; both recurrent memories
    for kind in ("expert", "recurrent", "integrator"):
        path = save_policy(random_task_policy(task, kind, seed=2), tmp_path / f"{kind}.json")
        g = run_task_graph(
            "diff_drive",
            path,
            200,
            tmp_path / f"bag_{kind}",
            seed=5,
            log_dir=tmp_path / "logs" / kind,
        )
        assert g["check"]["exact"], g["check"]
        assert g["check"]["reward_mismatches"] == 0 and g["check"]["lambda_error"] == 0.0
        assert g["topics"] == ["/odom", "/cmd_vel"]
        results[kind] = g
        # the same seed offline: the sim's start is run 0 of the evaluation's seed
        ro = rollout(load_task_policy(path, task), task, 1, 200, seed=5, deterministic=True)
        np.testing.assert_allclose(g["fractions"]["dock"], ro.rewards[:, 0, 0].mean())
        np.testing.assert_allclose(g["objective"], ro.objective[:, 0].mean(), atol=1e-9)
    from rosbags.highlevel import AnyReader

    with AnyReader([tmp_path / "bag_expert"]) as reader:  # rosbags alone reads the bag
        types = {c.topic: c.msgtype for c in reader.connections}
    assert types["/odom"] == "nav_msgs/msg/Odometry"
    assert types["/cmd_vel"] == "geometry_msgs/msg/TwistStamped"


@pytest.mark.graph
def test_fixed_rate_mode_steps_on_its_clock_and_counts_the_step_gap(installed, tmp_path):
    """A robot that cannot be lock-step: the sim steps at rate_hz with the latest command and
    says on /diagnostics how stale the commands were."""
    from gail_trainer.task_pipeline.graph import run_task_graph

    task = DiffDriveTask()
    path = save_policy(random_task_policy(task, "recurrent", seed=4), tmp_path / "r.json")
    g = run_task_graph(
        "diff_drive",
        path,
        60,
        tmp_path / "bag",
        seed=1,
        sim_params={"mode": "fixed_rate", "rate_hz": 20.0},
        log_dir=tmp_path / "logs",
    )
    sim = g["diagnostics"]["task_sim_node"]
    assert sim["steps"] == 60
    # every step applied the latest command; its gap is counted, never negative
    assert sim.get("step_gap", 0) >= 0 and sim.get("actions", 0) >= 50
    assert g["wall_s"] >= 60 / 20.0 * 0.9  # on the sim's clock, not as fast as it can


def test_half_cheetah_velocity_tiny_profile_end_to_end(tmp_path):
    """The MuJoCo task through every offline stage (a smoke run: the tiny budget learns little)."""
    cmd = [
        sys.executable,
        "-m",
        "gail_trainer.pipeline.main_job",
        "--task",
        "half_cheetah_velocity",
        "--profile",
        "tiny",
        "--set",
        "baseline_budget=20000",  # a fixed budget: the three learners side by side
        "--out",
        str(tmp_path),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "[expert, primal_dual, unconstrained] running side by side" in proc.stdout
    out = tmp_path / "half_cheetah_velocity-tiny"
    summary = json.loads((out / "summary.json").read_text())
    for name, b in summary["benchmark"].items():  # the benchmark's units, from the same runs
        s = summary["policies"][name]
        assert b["runs"] == 8 and b["cost_limit"] == 25.0
        assert b["return_mean"] == pytest.approx(1000 * s["objective"]["mean"], abs=0.01)
        assert b["cost_mean"] == pytest.approx(1000 * (1 - s["regions"]["speed_ok"]["mean"]))
        assert b["cost_worst"] == round(1000 * (1 - s["regions"]["speed_ok"]["worst"]))
    assert summary["training"]["primal_dual"]["env_steps"] == 20000
    assert "| published (OmniSafe, 1M steps) | SAC-Lag |" in (out / "report.md").read_text()
    assert (out / "benchmark_per_run.png").stat().st_size > 10_000
    assert set(summary["policies"]) == POLICIES
    for s in summary["policies"].values():
        r = s["regions"]["speed_ok"]
        assert r["requirement"] == 0.975 and 0.0 <= r["worst"] <= r["mean"] <= 1.0
        assert s["steps"] == 1000 and np.isfinite(s["objective"]["mean"])
    assert summary["graph"] == {}  # a black-box task has no live graph


def test_a_recurrent_policy_distilled_from_recorded_graph_bags(installed, tmp_path):
    """Bags of an expert's live diff_drive graph are demos: equal to the offline core's run of
    the same seed, and the CLI distils a policy from them; bad input is one line, exit 2."""
    from acrl_sim.task_recorder import TaskBagError
    from gail_trainer.task_pipeline.bag_demos import demos_from_bags
    from gail_trainer.task_pipeline.graph import run_task_graph

    task = DiffDriveTask()
    expert = save_policy(random_task_policy(task, "expert", seed=2), tmp_path / "expert.json")
    bags = []
    for seed in (5, 6):
        bags.append(tmp_path / f"bag_{seed}")
        run_task_graph("diff_drive", expert, 120, bags[-1], seed=seed)
    pol = load_task_policy(expert, task)
    demo = demos_from_bags(task, pol, bags)
    for i, seed in enumerate((5, 6)):
        ro = rollout(pol, task, 1, 120, seed=seed, deterministic=True, keep_demo=True, labeller=pol)
        for name in ("features", "actions", "labels", "lambdas", "rewards"):
            np.testing.assert_allclose(
                getattr(demo, name)[:, i], getattr(ro, name)[:, 0], atol=1e-6, err_msg=name
            )
        np.testing.assert_allclose(demo.objective[:, i], ro.objective[:, 0], atol=1e-9)
    other = DiffDriveTask.from_config({"requirements": [0.3, 0.99]})
    with pytest.raises(TaskBagError, match="recorded for another task config"):
        demos_from_bags(other, pol, bags)
    out = tmp_path / "recurrent.json"
    cmd = [
        sys.executable,
        "-m",
        "gail_trainer.task_pipeline.bag_demos",
        "--task",
        "diff_drive",
        "--expert",
        str(expert),
        "--bags",
        *map(str, bags),
        "--out",
        str(out),
        "--profile",
        "tiny",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    made = load_task_policy(out, task)  # checked against the task
    assert made.is_recurrent and made.metadata["demos"] == {
        "bags": [str(b) for b in bags],
        "runs": 2,
        "steps": 120,
    }
    before = out.read_bytes()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert again.returncode == 2 and again.stderr.count("\n") == 1 and "exists" in again.stderr
    assert out.read_bytes() == before  # nothing overwritten
    cmd[cmd.index("--expert") + 1] = str(out)  # a lambda-free policy did not drive the runs
    cmd[cmd.index("--out") + 1] = str(tmp_path / "other.json")
    bad = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert bad.returncode == 2 and "not an expert" in bad.stderr, bad.stderr
    assert not (tmp_path / "other.json").exists()


def test_a_distiller_stops_only_with_the_objective_at_its_floor():
    """The expert's objective less objective_tolerance of it: a student meeting the
    requirements below it (a HalfCheetah that stands still) is not confirmed."""
    from gail_trainer.task_pipeline.distill import _good, objective_floor
    from gail_trainer.task_pipeline.learners import EVAL_SEED

    task = DiffDriveTask()
    expert = random_task_policy(task, "expert", seed=1)
    cfg = {"eval_runs": 4, "deterministic": True, "objective_tolerance": 0.05}
    floor = objective_floor(expert, task, cfg)
    s, _ = evaluate(expert, task, "expert", 4, seed=EVAL_SEED, deterministic=True)
    o = s["objective"]["mean"]
    assert floor == pytest.approx(o - 0.05 * abs(o))
    assert _good({"meets_criterion": True, "objective": {"mean": floor}}, floor)
    assert not _good({"meets_criterion": True, "objective": {"mean": floor - 1e-9}}, floor)
    assert not _good({"meets_criterion": False, "objective": {"mean": floor + 1.0}}, floor)
    assert _good({"meets_criterion": True, "objective": {"mean": -5.0}}, None)
    assert objective_floor(None, task, cfg) is None


def test_set_takes_several_overrides_per_flag_or_one_per_flag():
    """``--set a=1 b=2`` and ``--set a=1 --set b=2`` are the same overrides (as the benches)."""
    from gail_trainer.task_pipeline.job import parse

    _, _, one = parse(["--task", "diff_drive", "--set", "eval_runs=7", "demo_runs=9"])
    _, _, two = parse(["--task", "diff_drive", "--set", "eval_runs=7", "--set", "demo_runs=9"])
    assert one == two and (one["eval_runs"], one["demo_runs"]) == (7, 9)
