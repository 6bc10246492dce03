"""A short A-CRL training beats random weights; exports load in the node format; CLI errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from acrl_policy.policy_file import load_policy, save_policy
from acrl_policy.untrained import random_policy
from acrl_sim.world import TaskConfig
from gail_trainer.expert.train_expert import train_expert
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.report.evaluation import evaluate

TASK = TaskConfig()


@pytest.fixture(scope="module")
def short_expert(tmp_path_factory):
    cfg = load_profile(
        config_dir() / "expert.yaml",
        "default",
        ["total_steps=75000", "eval_every=1000000", "seed=0"],
    )
    out = tmp_path_factory.mktemp("expert") / "expert.json"
    policy, report = train_expert(cfg, TASK, out, show_progress=False)
    return out, policy, report


def test_short_training_beats_random_weights(short_expert):
    path, _, report = short_expert
    trained = load_policy(path, 2)
    assert trained.is_expert and report["env_steps"] >= 75000
    s_trained, _ = evaluate(trained, TASK, runs=50, steps=2000, seed=1)
    s_random, _ = evaluate(random_policy(TASK.region_names, seed=0), TASK, 50, 2000, seed=1)
    for name in TASK.region_names:
        t, r = s_trained["regions"][name], s_random["regions"][name]
        assert t["mean"] > r["mean"] + 0.15, (t, r)
        assert t["worst"] > r["worst"]
        assert t["lambda_final_mean"] < r["lambda_final_mean"]


def test_exported_file_is_the_trained_actor(short_expert):
    path, policy, _ = short_expert
    loaded = load_policy(path)
    s = np.random.default_rng(0).uniform(0, 10, (20, 2))
    lam = np.random.default_rng(1).uniform(0, 8, (20, 2))
    np.testing.assert_allclose(
        loaded.act(s, lam, deterministic=True), policy.act(s, lam, deterministic=True), atol=1e-4
    )
    meta = json.loads(path.read_text())
    assert meta["training"]["config"]["normalize_reward"] is True


def run_cli(*args):
    return subprocess.run(
        [sys.executable, "-m", *args], capture_output=True, text=True, timeout=120
    )


def test_cli_errors_are_one_line_and_overwrite_nothing(tmp_path):
    three = save_policy(random_policy(["a", "b", "c"]), tmp_path / "three.json")
    good = save_policy(random_policy(["red", "blue"]), tmp_path / "good.json")
    before = good.read_bytes(), good.with_suffix(".npz").read_bytes()
    out_dir = tmp_path / "eval"
    p = run_cli("gail_trainer.report.evaluate", "--policy", str(three), "--out-dir", str(out_dir))
    assert p.returncode != 0 and "three.json: policy is for 3 region(s)" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and not out_dir.exists()
    npz = tmp_path / "trunc.npz"
    trunc = save_policy(random_policy(["red", "blue"]), tmp_path / "trunc.json")
    npz.write_bytes(npz.read_bytes()[:50])
    p = run_cli("gail_trainer.report.evaluate", "--policy", str(trunc), "--out-dir", str(out_dir))
    assert p.returncode != 0 and "sha256" in p.stderr and not out_dir.exists()
    p = run_cli("gail_trainer.expert.train_expert", "--out", str(good), "--set", "learning_rat=1")
    assert p.returncode != 0 and "unknown key" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
    cfg = tmp_path / "task.yaml"
    cfg.write_text("world:\n  regions: 3\n")
    p = run_cli("gail_trainer.expert.train_expert", "--out", str(good), "--task-config", str(cfg))
    assert p.returncode != 0 and "task.yaml: world.regions" in p.stderr
    assert (good.read_bytes(), good.with_suffix(".npz").read_bytes()) == before


def test_a_three_region_task_stops_training_at_its_own_criterion(tmp_path):
    """Requirements 0.12 / 0.12 / 0.06 over three discs: the criterion comes from them (mean >=
    c_i, worst >= c_i - 0.01), not from the thesis's 0.40, so training stops long before its
    budget, at the first evaluation that meets them with the margin."""
    from acrl_sim.world import load_task_config, task_config_from_dict

    root = Path(__file__).resolve().parents[1]
    data = load_task_config(root / "src/acrl_sim/config/task_three_regions.yaml").to_dict()
    for reg, c in zip(data["world"]["regions"], (0.12, 0.12, 0.06), strict=True):
        reg["requirement"] = c
    task = task_config_from_dict(data)
    cfg = load_profile(
        config_dir() / "expert.yaml",
        "default",
        ["total_steps=400000", "eval_every=10000", "eval_runs=20", "eval_steps=2000", "seed=0"],
    )
    policy, report = train_expert(cfg, task, tmp_path / "three.json", show_progress=False)
    assert report["criterion"]["mean"] == {"red": 0.12, "blue": 0.12, "green": 0.06}
    assert report["criterion"]["worst"] == {"red": 0.11, "blue": 0.11, "green": 0.05}
    reached = report["reached_criterion_at"]
    assert reached is not None and report["env_steps"] == reached["env_steps"] < 400000
    last = report["evaluations"][-1]
    assert last["margin"] >= cfg["stop_margin"]
    assert all(not row["margin"] >= cfg["stop_margin"] for row in report["evaluations"][:-1])
    assert any(last[f"{n}_mean"] < 0.40 for n in task.region_names)  # 0.40 would not stop it
    assert load_policy(tmp_path / "three.json", 3).regions == ["red", "blue", "green"]


def test_training_past_the_criterion_exports_the_evaluation_that_met_it(tmp_path):
    """``stop_on_criterion=false`` trains the whole budget (the curve goes on), and
    ``export_reached`` exports the first evaluated policy that met the criterion: evaluated again
    with that evaluation's seed, the file reproduces its logged row, not the last one."""
    from acrl_sim.world import load_task_config, task_config_from_dict
    from gail_trainer.report.evaluation import log_columns

    root = Path(__file__).resolve().parents[1]
    data = load_task_config(root / "src/acrl_sim/config/task_three_regions.yaml").to_dict()
    for reg, c in zip(data["world"]["regions"], (0.12, 0.12, 0.06), strict=True):
        reg["requirement"] = c
    task = task_config_from_dict(data)
    over = ["eval_every=10000", "eval_runs=20", "eval_steps=2000", "seed=0"]
    cfg = load_profile(
        config_dir() / "expert.yaml",
        "default",
        [*over, "total_steps=150000", "stop_on_criterion=false", "export_reached=true"],
    )
    _, report = train_expert(cfg, task, tmp_path / "e.json", show_progress=False)
    reached, rows = report["reached_criterion_at"], report["evaluations"]
    assert reached is not None and report["env_steps"] >= 150000 > reached["env_steps"]
    assert len(rows) == 15 and "first that met" in report["exported"]
    k = next(i for i, r in enumerate(rows) if r["env_steps"] == reached["env_steps"])
    exported = load_policy(tmp_path / "e.json", task=task)
    again, _ = evaluate(exported, task, 20, 2000, seed=10_000 + k)
    cols = log_columns(again)
    assert all(abs(cols[c] - rows[k][c]) < 1e-9 for c in cols), (cols, rows[k])
    last, _ = evaluate(exported, task, 20, 2000, seed=10_000 + len(rows) - 1)
    assert log_columns(last) != {c: rows[-1][c] for c in cols}
