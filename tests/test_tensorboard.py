"""TensorBoard logs of the trainers hold what their CSV logs hold (read back with tensorboard's
own event reader), beside SB3's scalars and the discriminator's loss and accuracy."""

import csv
import math

import pytest
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from test_gail import ScriptedExpert, as_transitions
from test_gail import cfg as gail_cfg

from acrl_sim.world import TaskConfig
from gail_trainer.distill.train_distilled import train_to_files
from gail_trainer.expert.train_expert import train_expert
from gail_trainer.pipeline.profiles import config_dir, load_profile

TASK = TaskConfig()


def read_scalars(folder):
    """{tag: {step: value}} of every event file in ``folder``."""
    acc = EventAccumulator(str(folder), size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: {ev.step: ev.value for ev in acc.Scalars(tag)} for tag in acc.Tags()["scalars"]}


def assert_csv_in_events(csv_path, scalars, step_key):
    """Every finite numeric cell of the CSV is ``eval/<column>`` at the row's step (float32)."""
    rows = list(csv.DictReader(csv_path.read_text().splitlines()))
    assert rows, csv_path
    checked = 0
    for row in rows:
        step = int(row[step_key])
        for key, text in row.items():
            if key == step_key:
                continue
            value = {"True": 1.0, "False": 0.0}.get(text)
            value = float(text) if value is None else value
            if not math.isfinite(value):
                assert step not in scalars.get(f"eval/{key}", {}), (key, step)
                continue
            logged = scalars[f"eval/{key}"][step]
            assert logged == pytest.approx(value, rel=1e-6, abs=1e-6), (key, step, logged, value)
            checked += 1
    return checked


def test_expert_events_hold_sb3_scalars_and_the_evaluation_rows(tmp_path):
    cfg = load_profile(
        config_dir() / "expert.yaml",
        "default",
        ["total_steps=6000", "eval_every=2000", "eval_runs=5", "eval_steps=200"],
    )
    tb, log = tmp_path / "tb", tmp_path / "expert.train.csv"
    train_expert(cfg, TASK, tmp_path / "expert.json", log, False, tensorboard=tb)
    scalars = read_scalars(tb)
    assert assert_csv_in_events(log, scalars, "env_steps") >= 3 * (4 + 3 * TASK.num_regions)
    assert "train/actor_loss" in scalars and "train/critic_loss" in scalars  # SB3's own
    assert {f"eval/{n}_lambda_final_mean" for n in TASK.region_names} <= set(scalars)


def test_gail_events_hold_the_discriminator_and_the_evaluation_rows(tmp_path):
    cfg = gail_cfg(total_steps=4096, n_steps=64, eval_every=2048, bc_epochs=1, eval_runs=5)
    demos = as_transitions(ScriptedExpert(), 20, 300, seed=3)
    tb = tmp_path / "tb"
    train_to_files("memoryless", cfg, TASK, demos, tmp_path / "d.json", False, tb)
    scalars = read_scalars(tb)
    rows = assert_csv_in_events(tmp_path / "d.train.csv", scalars, "env_steps")
    assert rows >= 3 * 6  # the start and two evaluations
    rollouts = 4096 // (64 * cfg["num_envs"])
    per_rollout = ["gail/disc_loss", "gail/disc_accuracy", "gail/rollout_reward_outside"]
    per_rollout += [
        f"gail/rollout_{q}_{n}" for q in ("fraction", "reward") for n in TASK.region_names
    ]
    for key in per_rollout:
        assert len(scalars[key]) == rollouts, scalars.get(key)
        assert all(math.isfinite(v) for v in scalars[key].values())
    assert 0.0 <= min(scalars["gail/disc_accuracy"].values()) <= 1.0
    fractions = [scalars[f"gail/rollout_fraction_{n}"] for n in TASK.region_names]
    assert all(0.0 <= sum(f[k] for f in fractions) <= 1.0 for k in fractions[0])
    assert "train/policy_gradient_loss" in scalars  # PPO's own


def test_recurrent_events_hold_every_epoch_and_each_update(tmp_path):
    cfg = load_profile(config_dir() / "recurrent.yaml", "default")
    cfg.update(
        epochs=3,
        hidden_size=8,
        batch_runs=8,
        eval_every_epochs=2,
        eval_runs=5,
        eval_steps=200,
        js_max_runs=10,
    )
    demos = as_transitions(ScriptedExpert(), 30, 200, seed=4)
    tb = tmp_path / "tb"
    train_to_files("recurrent", cfg, TASK, demos, tmp_path / "r.json", False, tb)
    scalars = read_scalars(tb)
    assert assert_csv_in_events(tmp_path / "r.train.csv", scalars, "epoch") > 3 * 3
    assert sorted(scalars["eval/heldout_nll"]) == [1, 2, 3]
    assert sorted(scalars["eval/js_to_demos"]) == [2, 3]  # the evaluated epochs only
    updates = 3 * -(-27 // 8)  # 27 training runs after the holdout of 3
    assert sorted(scalars["train/nll"]) == list(range(1, updates + 1))
