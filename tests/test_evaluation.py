"""Evaluation under the dual dynamics: agrees with the cores, and the time-average bound."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acrl_policy.untrained import random_policy
from acrl_sim.world import TaskConfig, World
from dual_updater.dual import dual_trajectory
from gail_trainer.report.evaluation import evaluate, passages, rollout

TASK = TaskConfig()


def test_rollout_lambda_is_the_dual_core_on_the_recorded_rewards():
    pol = random_policy(TASK.region_names, seed=2)
    ro = rollout(pol, TASK, runs=6, steps=400, seed=1)
    world = World(TASK)
    assert np.array_equal(ro.rewards, world.constraint_rewards(ro.states.astype(np.float64)))
    offline = dual_trajectory(ro.rewards.astype(np.float64), TASK.requirements, 0.1, 1)
    np.testing.assert_allclose(ro.lambdas, offline, rtol=1e-6, atol=1e-5)  # stored as float32


def test_epoch_and_eta_are_honoured():
    pol = random_policy(TASK.region_names, seed=2)
    ro = rollout(pol, TASK, runs=3, steps=90, seed=4, eta=0.5, epoch=3)
    offline = dual_trajectory(ro.rewards.astype(np.float64), TASK.requirements, 0.5, 3)
    np.testing.assert_allclose(ro.lambdas, offline, rtol=1e-6, atol=1e-5)


def test_same_seed_same_figures():
    pol = random_policy(TASK.region_names, expert=False, seed=1)
    s1, _ = evaluate(pol, TASK, runs=10, steps=300, seed=3)
    s2, _ = evaluate(pol, TASK, runs=10, steps=300, seed=3)
    assert s1 == s2
    assert not s1["meets_criterion"]  # random weights do not satisfy the constraints


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), expert=st.booleans(), eta=st.sampled_from([0.05, 0.1, 0.3]))
def test_time_average_bound_for_any_policy(seed, expert, eta):
    """mean_t r_i >= c_i - lambda_{i,T} / (eta T) for every run and region (T_0 = 1)."""
    pol = random_policy(TASK.region_names, expert=expert, seed=seed, hidden=(8,))
    steps = 300
    ro = rollout(pol, TASK, runs=8, steps=steps, seed=seed, eta=eta)
    bound = TASK.requirements - ro.final_lambdas / (eta * steps)
    assert np.all(ro.time_fractions >= bound - 1e-9)


def test_evaluate_r100_t5000_has_the_protocols_shape():
    pol = random_policy(TASK.region_names, seed=0)
    summary, ro = evaluate(pol, TASK, runs=100, steps=5000, seed=0)
    assert ro.rewards.shape == (5000, 100, 2) and summary["runs"] == 100
    assert set(summary["regions"]) == {"red", "blue"}
    for r in summary["regions"].values():
        assert r["worst"] <= r["mean"] <= r["best"]


@pytest.mark.parametrize("deterministic", [True, False])
def test_distilled_policy_tracks_lambda_for_reporting(deterministic):
    pol = random_policy(TASK.region_names, expert=False, seed=5)
    ro = rollout(pol, TASK, runs=4, steps=200, seed=0, deterministic=deterministic)
    assert ro.lambdas.max() > 0


def _rewards(*runs: str) -> np.ndarray:
    """``(T, R, 2)`` constraint rewards from one string per run: a red, b blue, 2 both, . none."""
    flags = {"a": (1, 0), "b": (0, 1), "2": (1, 1), ".": (0, 0)}
    return np.array([[flags[c] for c in run] for run in runs], dtype=np.uint8).swapaxes(0, 1)


def test_passages_count_crossings_between_regions_and_their_transit():
    r = _rewards("..aa..bb.ba", "...........", "aa.a..2.a..")
    # run 0: a -> b after 2 steps outside, b -> b is an excursion, b -> a directly; the first
    # entry is not a passage; run 2: a step in both counts as red, so it never crosses
    assert passages(r).tolist() == [2, 0]
    assert passages(_rewards("bb...2")).tolist() == [3]
    with pytest.raises(ValueError, match=r"expected \(T, R, m\)"):
        passages(r[:, 0])


@settings(max_examples=50, deadline=None)
@given(st.lists(st.text(alphabet="ab.", min_size=1, max_size=30), min_size=1, max_size=5))
def test_passages_agree_with_a_loop_over_each_run(runs):
    width = max(map(len, runs))
    runs = [run.ljust(width, ".") for run in runs]
    expected = []
    for run in runs:
        last, since = None, 0
        for c in run:
            if c == ".":
                since += 1
                continue
            if last is not None and c != last:
                expected.append(since)
            last, since = c, 0
    got = passages(_rewards(*runs))
    assert sorted(got.tolist()) == sorted(expected)
