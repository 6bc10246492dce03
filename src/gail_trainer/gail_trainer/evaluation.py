"""Evaluation of a policy under the dual dynamics of Algorithm 2, batched. No ROS imports.

R runs of T steps from uniform random starts, lambda_0 = 0, every step

    r_t = r(s_t);  a_t ~ pi(s_t, lambda_t)  (or pi(s_t) for a distilled policy);
    lambda_{t+1} from Algorithm 2;  s_{t+1} = f(s_t, a_t)

which is exactly what the live graph does (``run_graph``), so the two agree step by step for the
same start, seed and deterministic actions. For a distilled policy the multipliers are still
tracked, for reporting only.

The time fraction of run k in region i is ``mean_t r_i(s_t)`` over its T steps (including the
start: the calibration transient counts, as in the thesis's fig. 7).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy
from acrl_sim.world import TaskConfig, World
from dual_updater.dual import DualDynamics

#: The criteria of the issues: mean over runs >= MEAN, worst run >= WORST, in every region.
EXPERT_CRITERION = {"mean": 0.40, "worst": 0.39}
DISTILLED_CRITERION = {"mean": 0.40, "worst": 0.35}


@dataclass
class Rollout:
    """Per-step records of R runs: ``rewards (T, R, m)``, ``lambdas (T, R, m)``, ``states``."""

    rewards: np.ndarray
    lambdas: np.ndarray
    states: np.ndarray
    final_lambdas: np.ndarray
    actions: np.ndarray | None = None  #: ``(T, R, 2)`` float64 when ``keep_actions``

    @property
    def time_fractions(self) -> np.ndarray:
        """``(R, m)``: the fraction of its steps each run spent in each region."""
        return self.rewards.mean(axis=0)

    def running_fractions(self) -> np.ndarray:
        """``(T, R, m)``: the fraction up to and including each step."""
        t = np.arange(1, self.rewards.shape[0] + 1, dtype=np.float64)[:, None, None]
        return np.cumsum(self.rewards, axis=0, dtype=np.float64) / t


def rollout(
    policy: Policy,
    task: TaskConfig,
    runs: int = 100,
    steps: int = 5000,
    seed: int = 0,
    deterministic: bool = False,
    eta: float | None = None,
    epoch: int | None = None,
    starts: np.ndarray | None = None,
    keep_states: bool = True,
    keep_actions: bool = False,
) -> Rollout:
    """Run ``policy`` with the dual dynamics; ``starts (R, 2)`` overrides the random starts."""
    world = World(task)
    rng = np.random.default_rng(seed)
    s = world.random_states(rng, runs) if starts is None else np.array(starts, dtype=np.float64)
    dual = DualDynamics(task.requirements, eta or task.dual.eta, epoch or task.dual.epoch, runs)
    m = task.num_regions
    rewards = np.empty((steps, runs, m), dtype=np.uint8)
    lambdas = np.empty((steps, runs, m), dtype=np.float64 if keep_actions else np.float32)
    dtype = np.float64 if keep_actions else np.float32  # demos keep exact positions
    states = np.empty((steps, runs, 2), dtype=dtype) if keep_states else np.empty(0)
    actions = np.empty((steps, runs, 2)) if keep_actions else None
    for t in range(steps):
        r = world.constraint_rewards(s)
        rewards[t] = r
        lambdas[t] = dual.lambdas
        if keep_states:
            states[t] = s
        a = policy.act(s, dual.lambdas if policy.is_expert else None, rng, deterministic)
        if actions is not None:
            actions[t] = a
        dual.step(r)
        s = world.step(s, a)
    return Rollout(rewards, lambdas, states, dual.lambdas.copy(), actions)


def summarize(ro: Rollout, task: TaskConfig, criterion: dict[str, float]) -> dict[str, Any]:
    """The figures of the criterion and the lambda statistics, per region (plain data)."""
    frac = ro.time_fractions
    lam_avg = ro.lambdas.astype(np.float64).mean(axis=0)
    regions = {}
    for i, name in enumerate(task.region_names):
        regions[name] = {
            "requirement": float(task.requirements[i]),
            "mean": float(frac[:, i].mean()),
            "worst": float(frac[:, i].min()),
            "best": float(frac[:, i].max()),
            "lambda_final_mean": float(ro.final_lambdas[:, i].mean()),
            "lambda_final_max": float(ro.final_lambdas[:, i].max()),
            "lambda_max": float(ro.lambdas[:, :, i].max()),
            "lambda_running_average_mean": float(lam_avg[:, i].mean()),
        }
    ok = all(
        r["mean"] >= criterion["mean"] and r["worst"] >= criterion["worst"]
        for r in regions.values()
    )
    runs, steps = ro.rewards.shape[1], ro.rewards.shape[0]
    return {
        "runs": runs,
        "steps": steps,
        "criterion": dict(criterion),
        "meets_criterion": bool(ok),
        "regions": regions,
    }


def evaluate(
    policy: Policy,
    task: TaskConfig,
    runs: int = 100,
    steps: int = 5000,
    seed: int = 0,
    deterministic: bool = False,
    criterion: dict[str, float] | None = None,
) -> tuple[dict[str, Any], Rollout]:
    """Roll out and summarise; the criterion defaults to the expert's or distilled one's."""
    if criterion is None:
        criterion = EXPERT_CRITERION if policy.is_expert else DISTILLED_CRITERION
    ro = rollout(policy, task, runs, steps, seed, deterministic)
    return summarize(ro, task, criterion), ro


def occupancy_histogram(states: np.ndarray, size: float, bins: int = 50) -> np.ndarray:
    """The state-visitation histogram ``(bins, bins)`` of positions ``(..., 2)`` over the square
    ``[0, size]^2``, normalised to sum 1 (index ``[ix, iy]``)."""
    xy = np.asarray(states, dtype=np.float64).reshape(-1, 2)
    idx = np.clip((xy / size * bins).astype(np.int64), 0, bins - 1)
    h = np.bincount(idx[:, 0] * bins + idx[:, 1], minlength=bins * bins).astype(np.float64)
    return (h / h.sum()).reshape(bins, bins)


def js_divergence(p: np.ndarray, q: np.ndarray) -> float:
    """Jensen-Shannon divergence of two histograms, in bits (0 = equal, 1 = disjoint)."""
    p = np.asarray(p, dtype=np.float64).ravel()
    q = np.asarray(q, dtype=np.float64).ravel()
    p, q = p / p.sum(), q / q.sum()
    m = 0.5 * (p + q)

    def kl(a: np.ndarray) -> float:
        nz = a > 0
        return float((a[nz] * np.log2(a[nz] / m[nz])).sum())

    return 0.5 * kl(p) + 0.5 * kl(q)


def occupancy_js(states_a: np.ndarray, states_b: np.ndarray, size: float, bins: int = 50) -> float:
    """JS divergence between the 50 x 50 visitation histograms of two state samples."""
    return js_divergence(
        occupancy_histogram(states_a, size, bins), occupancy_histogram(states_b, size, bins)
    )
