"""Evaluation of a policy under the dual dynamics of Algorithm 2, batched. No ROS imports.

R runs of T steps from uniform random starts, lambda_0 = 0, every step

    r_t = r(s_t);  a_t ~ pi(s_t, lambda_t)  (pi(s_t) for a distilled policy, pi(s_t | h_t) with
    h_t = GRU(h_{t-1}, s_t), h_{-1} = 0, for a recurrent one);
    lambda_{t+1} from Algorithm 2;  s_{t+1} = f(s_t, a_t)

which is exactly what the live graph does (``run_graph``), so the two agree step by step for the
same start, seed and deterministic actions. For a lambda-free policy the multipliers are still
tracked, for reporting only. A recurrent policy gets a fresh memory per run.

**Criteria come from the task.** Region i asks for a time fraction c_i. The expert's criterion
(and the recurrent policy's, which is meant to reproduce it) is mean >= c_i and worst run >=
c_i - 0.01 in every region, over 100 runs x 5,000 steps. The memoryless pi(s) can meet the
requirement only in expectation (its per-run error shrinks like 1/sqrt(T)), so its pass/fail is
mean >= c_i; its worst run is reported against the memoryless bound.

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

#: the expert's per-run criterion: worst run >= c_i - WORST_TOLERANCE
WORST_TOLERANCE = 0.01
#: runs of ``evaluate`` a live graph's recording is checked against (``main_job``, its ETA)
BAG_CHECK_RUNS = 200


def expert_criterion(task: TaskConfig) -> dict[str, Any]:
    """Per region: mean >= c_i and worst run >= c_i - 0.01 (plain data, by region name)."""
    c = dict(zip(task.region_names, task.requirements.tolist(), strict=True))
    return {
        "name": "per run",
        "mean": c,
        "worst": {n: round(v - WORST_TOLERANCE, 6) for n, v in c.items()},
    }


def distilled_criterion(task: TaskConfig, recurrent: bool = False) -> dict[str, Any]:
    """A lambda-free policy's criterion: the expert's for a recurrent one (``per run``); for a
    memoryless one ``in expectation``, mean >= c_i (its worst run is no pass/fail)."""
    if recurrent:
        return expert_criterion(task)
    c = dict(zip(task.region_names, task.requirements.tolist(), strict=True))
    return {"name": "in expectation", "mean": c, "worst": None}


def criterion_for(policy: Policy, task: TaskConfig) -> dict[str, Any]:
    if policy.is_expert:
        return expert_criterion(task)
    return distilled_criterion(task, recurrent=getattr(policy, "is_recurrent", False))


def criterion_text(crit: dict[str, Any]) -> str:
    """``per run: mean >= 0.4, worst >= 0.39`` (by region when the regions differ)."""

    def fmt(d: dict[str, float]) -> str:
        vals = set(d.values())
        return (
            f"{vals.pop():g}" if len(vals) == 1 else ", ".join(f"{n} {v:g}" for n, v in d.items())
        )

    text = f"{crit['name']}: mean >= {fmt(crit['mean'])}"
    return text + (f", worst >= {fmt(crit['worst'])}" if crit["worst"] is not None else "")


def criterion_margin(summary: dict[str, Any]) -> float:
    """The smallest margin of an evaluation summary over its criterion's bounds (>= 0: met)."""
    crit = summary["criterion"]
    out = np.inf
    for n, r in summary["regions"].items():
        out = min(out, r["mean"] - crit["mean"][n])
        if crit["worst"] is not None:
            out = min(out, r["worst"] - crit["worst"][n])
    return float(out)


@dataclass
class Rollout:
    """Per-step records of R runs: ``rewards (T, R, m)``, ``lambdas (T, R, m)``, ``states``."""

    rewards: np.ndarray
    lambdas: np.ndarray
    states: np.ndarray
    final_lambdas: np.ndarray
    actions: np.ndarray | None = None  #: ``(T, R, 2)`` float64 when ``keep_actions``
    memory: np.ndarray | None = None  #: a recurrent policy's kept hidden states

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
    keep_memory_every: int = 0,
) -> Rollout:
    """Run ``policy`` with the dual dynamics; ``starts (R, 2)`` overrides the random starts.
    ``keep_memory_every`` > 0 keeps a recurrent policy's hidden state every that many steps
    (``Rollout.memory (T', R, H)``, at steps 0, k, 2k, ...)."""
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
    recurrent = getattr(policy, "is_recurrent", False)
    memory = policy.initial_memory(runs) if recurrent else None
    kept: list[np.ndarray] = []
    for t in range(steps):
        r = world.constraint_rewards(s)
        rewards[t] = r
        lambdas[t] = dual.lambdas
        if keep_states:
            states[t] = s
        lam = dual.lambdas if policy.is_expert else None
        if recurrent:
            a = policy.act(s, lam, rng, deterministic, memory=memory)
            if keep_memory_every and t % keep_memory_every == 0:
                kept.append(memory.astype(np.float32))
        else:
            a = policy.act(s, lam, rng, deterministic)
        if actions is not None:
            actions[t] = a
        dual.step(r)
        s = world.step(s, a)
    mem = np.stack(kept) if kept else None
    return Rollout(rewards, lambdas, states, dual.lambdas.copy(), actions, mem)


def summarize(ro: Rollout, task: TaskConfig, criterion: dict[str, Any]) -> dict[str, Any]:
    """The figures of the criterion and the lambda statistics, per region (plain data);
    ``per_run`` holds every run's time fraction."""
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
            "per_run": [round(float(v), 5) for v in frac[:, i]],
        }
    runs, steps = ro.rewards.shape[1], ro.rewards.shape[0]
    out = {
        "runs": runs,
        "steps": steps,
        "criterion": criterion,
        "regions": regions,
    }
    out["meets_criterion"] = bool(criterion_margin(out) >= 0)
    return out


def log_columns(summary: dict[str, Any]) -> dict[str, float]:
    """A training log's columns of an evaluation summary: per region the mean and worst-run
    time fraction and the mean final lambda."""
    row: dict[str, float] = {}
    for name, r in summary["regions"].items():
        row[f"{name}_mean"] = round(r["mean"], 4)
        row[f"{name}_worst"] = round(r["worst"], 4)
        row[f"{name}_lambda_final_mean"] = round(r["lambda_final_mean"], 3)
    return row


def evaluate(
    policy: Policy,
    task: TaskConfig,
    runs: int = 100,
    steps: int = 5000,
    seed: int = 0,
    deterministic: bool = False,
    criterion: dict[str, Any] | None = None,
) -> tuple[dict[str, Any], Rollout]:
    """Roll out and summarise; the criterion defaults to the one of the policy's kind."""
    if criterion is None:
        criterion = criterion_for(policy, task)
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


def passages(rewards: np.ndarray) -> np.ndarray:
    """How runs move between the regions: from the constraint rewards ``(T, R, m)`` of R runs,
    one entry per passage, the number of steps outside every region it took. A passage is a
    step in region j whose last step in a region was in region i != j; leaving a region and
    coming back to it is not one, nor is a run's first entry. A step in several regions counts
    as in the lowest-numbered of them.

    The expert's lambda sends it across at regular intervals; a memoryless policy crosses only
    as often as its rare leave-a-region choices add up to, which is what its per-run spread and
    the slow mixing of a poor fit come from (``bench/occupancy_bound.py``)."""
    r = np.asarray(rewards) > 0
    if r.ndim != 3:
        raise ValueError(f"rewards: expected (T, R, m), got shape {r.shape}")
    t = np.arange(r.shape[0])[:, None]
    label = np.where(r.any(axis=2), r.argmax(axis=2), -1)
    last = np.maximum.accumulate(np.where(label >= 0, t, -1), axis=0)
    before = np.vstack([np.full((1, r.shape[1]), -1), last[:-1]])
    came_from = np.where(before >= 0, np.take_along_axis(label, before.clip(0), axis=0), -1)
    crossed = (label >= 0) & (came_from >= 0) & (label != came_from)
    return (t - before - 1)[crossed]


def memory_probe(
    policy: Policy,
    task: TaskConfig,
    runs: int = 40,
    steps: int = 5000,
    seed: int = 3,
    every: int = 5,
) -> dict[str, Any]:
    """What a recurrent policy's memory learned: the R^2 of a linear readout (least squares with
    intercept) of its hidden state onto lambda_t of Algorithm 2 along the same runs, fitted on
    half the runs and scored on the other half, per region."""
    ro = rollout(policy, task, runs, steps, seed=seed, keep_memory_every=every)
    h = ro.memory.astype(np.float64)  # (T', R, H)
    lam = ro.lambdas[::every].astype(np.float64)  # the lambda each kept state acted with
    half = runs // 2
    x_fit = np.concatenate(
        [h[:, :half].reshape(-1, h.shape[2]), np.ones((h.shape[0] * half, 1))], 1
    )
    x_val = h[:, half:].reshape(-1, h.shape[2])
    x_val = np.concatenate([x_val, np.ones((len(x_val), 1))], 1)
    out: dict[str, Any] = {"runs": runs, "steps": steps, "every": every, "regions": {}}
    first_val = x_val[:: runs - half]  # the first held-out run, step by step
    trace: dict[str, Any] = {"step": list(range(0, steps, every)), "lambda": [], "readout": []}
    for i, n in enumerate(task.region_names):
        y_fit, y_val = lam[:, :half, i].ravel(), lam[:, half:, i].ravel()
        coef, *_ = np.linalg.lstsq(x_fit, y_fit, rcond=None)
        pred = x_val @ coef
        ss = float(((y_val - y_val.mean()) ** 2).sum())
        r2 = 1.0 - float(((y_val - pred) ** 2).sum()) / ss if ss > 0 else float("nan")
        out["regions"][n] = {"r2": r2, "lambda_mean": float(y_val.mean())}
        trace["lambda"].append(np.round(lam[:, half, i], 4).tolist())
        trace["readout"].append(np.round(first_val @ coef, 4).tolist())
    out["trace"] = trace
    return out
