"""The profiles' budgets as configured, and the ETA: its arithmetic, and its probes on tiny."""

import math

import pytest

from acrl_sim.world import TaskConfig
from gail_trainer.pipeline import eta
from gail_trainer.pipeline.main_job import PROFILES
from gail_trainer.pipeline.profiles import config_dir, load_profile


def configs(name: str):
    prof = PROFILES[name]
    return (
        prof,
        load_profile(config_dir() / "expert.yaml", prof["expert"], prof["expert_set"]),
        load_profile(config_dir() / "gail.yaml", prof["gail"], prof["gail_set"]),
        load_profile(config_dir() / "recurrent.yaml", prof["recurrent"], prof["recurrent_set"]),
    )


def test_thesis_scale_has_the_thesis_budgets_on_the_batched_trainers():
    prof, expert, gail, rec = configs("thesis-scale")
    default_expert = load_profile(config_dir() / "expert.yaml", "default")
    default_gail = load_profile(config_dir() / "gail.yaml", "default")
    # 1M expert steps on the batched SAC, trained to the end and evaluated all along
    assert expert["total_steps"] == 1_000_000 and expert["stop_on_criterion"] is False
    assert expert["export_reached"] is True and expert["eval_every"] == 25_000
    for key in ("num_envs", "gradient_steps", "batch_size", "net_arch"):
        assert expert[key] == default_expert[key], key
    assert expert["num_envs"] > 1
    assert prof["baseline_steps"] == 1_000_000
    assert (prof["demo_runs"], prof["demo_steps"]) == (10_000, 1000)
    # 15M learner steps of the default (batched) distillation
    assert gail["total_steps"] == 15_000_000
    for key in ("num_envs", "n_steps", "disc_sees_lambda", "directions", "learning_rate"):
        assert gail[key] == default_gail[key], key
    # the recurrent trainer: at least as many sequence steps as the memoryless learner's budget
    train_runs = prof["demo_runs"] - round(rec["holdout"] * prof["demo_runs"])
    assert rec["epochs"] * train_runs * prof["demo_steps"] >= gail["total_steps"]
    assert (prof["eval_runs"], prof["eval_steps"]) == (100, 5000)
    budgets = eta.stage_budgets(*configs("thesis-scale"))
    assert budgets["expert"] == "1,000,000 SAC steps, 40 evaluations"
    assert budgets["baseline"].startswith("1,000,000 SAC steps")
    assert budgets["demos"] == "10,000 x 1,000 transitions"
    assert budgets["gail"] == (
        "1 BC passes, 15,000,000 learner steps, 31 evaluations, 4 checkpoints confirmed on 4 seeds"
    )
    assert budgets["recurrent"] == "4 epochs over 9,000 runs, 4 evaluations"


def test_thesis_profile_stays_the_faithful_recipe():
    prof, expert, gail, _ = configs("thesis")
    assert (expert["num_envs"], expert["net_arch"], expert["total_steps"]) == (1, [256, 256], 10**6)
    assert expert["stop_on_criterion"] is False and expert["export_reached"] is False
    assert gail["total_steps"] == 15_000_000 and gail["bc_epochs"] == 0
    assert prof["baseline_steps"] == 1_000_000 and prof["demo_runs"] == 10_000


UNIT = {
    "sac_step": 1e-3,
    "baseline_step": 2e-3,
    "eval_step": 1e-2,
    "demo_write": 1e-5,
    "demo_read": 1e-6,
    "gail_step": 1e-4,
    "bc_sample": 1e-6,
    "gail_eval": 3.0,
    "recurrent_run_epoch": 0.05,
    "recurrent_eval": 4.0,
    "compare_gail": 5.0,
    "compare_recurrent": 6.0,
    "graph_step": 2e-3,
    "graph_startup": 7.0,
}


def test_plan_is_the_budget_times_the_measured_costs():
    cfgs = configs("thesis-scale")
    prof, expert, gail, rec = cfgs
    by = {x.stage: x for x in eta.plan(*cfgs, UNIT)}
    assert list(by) == list(eta.stage_budgets(*cfgs))
    assert by["expert"].seconds == pytest.approx(1e6 * 1e-3 + 40 * 5000 * 1e-2)
    assert not by["expert"].upper_bound  # it trains its whole budget
    assert by["baseline"].seconds == pytest.approx(1e6 * 2e-3 + 5000 * 1e-2)
    assert by["demos"].seconds == pytest.approx(1e7 * (1e-5 + 1e-6))
    # 31 evaluations, and 4 checkpoints evaluated again on 4 seeds each (select_checkpoint)
    assert by["gail"].seconds == pytest.approx(
        1e7 * 1e-6 + 1e7 * 1e-6 + 1.5e7 * 1e-4 + (31 + 4 * 4) * 3.0
    )
    assert by["recurrent"].seconds == pytest.approx(1e7 * 1e-6 + 4 * 9000 * 0.05 + 4 * 4.0)
    assert by["graph_expert"].seconds == pytest.approx(7.0 + 5000 * 2e-3 + 5000 * 1e-2 * 2)
    doubled = eta.plan(*cfgs, {k: 2 * v for k, v in UNIT.items()})
    assert sum(x.seconds for x in doubled) == pytest.approx(2 * sum(by[k].seconds for k in by))
    quick = {x.stage: x for x in eta.plan(*configs("quick"), UNIT)}
    assert quick["expert"].upper_bound  # the quick expert stops at its criterion
    text = eta.format_plan("thesis-scale", list(by.values()), 12.0)
    # the total is the job's time: the recurrent training runs beside every stage from the
    # end of the demos to the bound
    beside_names = list(by)[list(by).index("demos") + 1 : list(by).index("recurrent")]
    assert beside_names == [
        *("evaluate_expert", "baseline", "graph_expert"),
        *("gail", "evaluate_distilled", "graph_distilled", "bound"),
    ]
    beside = sum(by[k].seconds for k in beside_names)
    total = sum(x.seconds for x in by.values()) - min(by["recurrent"].seconds, beside)
    assert eta.total_seconds(list(by.values())) == pytest.approx(total)
    assert total < sum(x.seconds for x in by.values())
    assert text.splitlines()[-1].endswith(eta.duration(total)) and len(text.splitlines()) == 14


def test_duration():
    assert [eta.duration(s) for s in (12.4, 250, 3600 * 4 + 65 * 60)] == [
        "12 s",
        "4 min 10 s",
        "5 h 05 min",
    ]


@pytest.mark.graph
def test_probes_of_the_tiny_profile_measure_every_cost(installed):
    cost = eta.measure(*configs("tiny"), TaskConfig())
    assert set(cost) == set(UNIT)
    assert all(math.isfinite(v) and v >= 0 for v in cost.values()), cost
    for key in ("sac_step", "baseline_step", "eval_step", "gail_step", "graph_step"):
        assert cost[key] > 0, key
