"""Evaluation of a task policy under Algorithm 2, batched, with the objective. No ROS.

R runs of T steps (the task's ``run_steps``) from the task's reset distribution, lambda_0 = 0,
every step: ``a_t ~ pi(features(s_t), lambda_t)`` (a lambda-free policy gets no lambda, a
recurrent one its memory, fresh per run), ``s_{t+1} = f(s_t, a_t)``, the rewards of the
transition ``r_0(s_t, a_t, s_{t+1})`` and ``r_i(s_t, a_t, s_{t+1})``, and lambda_{t+1} from
Algorithm 2 on r_i, tracking the task's ``dual_requirements`` (c_i plus its execution
margin). A run's figure of requirement i is the average of r_i over its T transitions, its
objective the average of r_0.

Criteria come from the task's requirements, as the thesis pipeline's: the expert (and a
recurrent policy, meant to reproduce it) meets mean >= c_i and worst run >= c_i - 0.01 for every
requirement; a memoryless policy mean >= c_i (in expectation). The objective is reported, never
judged: its yardstick is the unconstrained learner's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy
from acrl_sim.tasks.api import Task
from dual_updater.dual import DualDynamics
from gail_trainer.report.evaluation import WORST_TOLERANCE, criterion_margin


def criterion(task: Task, kind: str) -> dict[str, Any]:
    """Per requirement: ``per run`` (expert, recurrent) or ``in expectation`` (memoryless);
    ``none`` for a policy judged by nothing (the unconstrained learner)."""
    c = dict(zip(task.constraint_names, task.requirements.tolist(), strict=True))
    if kind in ("expert", "recurrent"):
        worst = {n: round(v - WORST_TOLERANCE, 6) for n, v in c.items()}
        return {"name": "per run", "mean": c, "worst": worst}
    return {"name": "in expectation", "mean": c, "worst": None}


@dataclass
class TaskRollout:
    """Per-step records of R runs: constraint rewards ``(T, R, m)``, objective ``(T, R)``,
    lambda in force ``(T, R, m)``, states ``(T, R, d)`` and actions ``(T, R, A)`` (kept on
    request), the features each action was chosen from (demos only)."""

    rewards: np.ndarray
    objective: np.ndarray
    lambdas: np.ndarray
    states: np.ndarray | None
    actions: np.ndarray | None = None
    features: np.ndarray | None = None
    labels: np.ndarray | None = None  #: a labeller's action at every step (DAgger)

    @property
    def fractions(self) -> np.ndarray:
        return self.rewards.mean(axis=0)


def rollout(
    policy: Policy,
    task: Task,
    runs: int,
    steps: int | None = None,
    seed: int = 0,
    deterministic: bool = False,
    keep_states: bool = True,
    keep_demo: bool = False,
    labeller: Policy | None = None,
) -> TaskRollout:
    """Run ``policy`` under Algorithm 2 (``keep_demo``: also its features and actions;
    ``labeller``: also the deterministic action of that expert at every state, with the lambda
    Algorithm 2 gives along this run, clipped to the expert's training range [0, lambda_max])."""
    steps = steps or task.spec.run_steps
    sim = task.make_sim(runs, seed)
    rng = np.random.default_rng(seed + 7919)
    dual = DualDynamics(task.dual_requirements, task.spec.eta, task.spec.epoch, runs)
    m = task.num_constraints
    rewards = np.empty((steps, runs, m), dtype=np.float32)
    objective = np.empty((steps, runs), dtype=np.float64)
    lambdas = np.empty((steps, runs, m), dtype=np.float32)
    states = np.empty((steps + 1, runs, task.state_dim), dtype=np.float32) if keep_states else None
    k = len(task.feature_names)
    feats = np.empty((steps, runs, k), dtype=np.float32) if keep_demo else None
    actions = np.empty((steps, runs, task.action_dim), dtype=np.float32) if keep_demo else None
    memory = policy.initial_memory(runs) if policy.is_recurrent else None
    labels = None
    if labeller is not None:
        labels = np.empty((steps, runs, task.action_dim), dtype=np.float32)
    for t in range(steps):
        f = sim.features()
        if states is not None:
            states[t] = sim.states
        lam = dual.lambdas.copy()
        lambdas[t] = lam
        a = policy.act(f, lam if policy.is_expert else None, rng, deterministic, memory=memory)
        if keep_demo:
            feats[t], actions[t] = f, a
        if labels is not None:  # lambda within the range the expert was trained on
            lam_l = np.minimum(lam, task.spec.lambda_max) if labeller.is_expert else None
            labels[t] = labeller.act(f, lam_l, None, True)
        _, r0, r = sim.step(a)
        rewards[t], objective[t] = r, r0
        dual.step(r)
    if states is not None:
        states[steps] = sim.states
    return TaskRollout(rewards, objective, lambdas, states, actions, feats, labels)


def summarize(ro: TaskRollout, task: Task, crit: dict[str, Any] | None) -> dict[str, Any]:
    """Mean, worst and best run per requirement and of the objective (plain data); with a
    criterion, whether it is met and by what margin."""
    frac = ro.fractions.astype(np.float64)
    lam = ro.lambdas.astype(np.float64)
    regions = {}
    for i, name in enumerate(task.constraint_names):
        regions[name] = {
            "requirement": float(task.requirements[i]),
            "mean": float(frac[:, i].mean()),
            "worst": float(frac[:, i].min()),
            "best": float(frac[:, i].max()),
            "runs_below": int((frac[:, i] < task.requirements[i] - WORST_TOLERANCE).sum()),
            "lambda_final_mean": float(lam[-1, :, i].mean()),
            "lambda_mean": float(lam[:, :, i].mean()),
            "lambda_final_per_run": [round(float(v), 4) for v in lam[-1, :, i]],
            "per_run": [round(float(v), 5) for v in frac[:, i]],
        }
    obj = ro.objective.mean(axis=0)
    out: dict[str, Any] = {
        "runs": int(ro.rewards.shape[1]),
        "steps": int(ro.rewards.shape[0]),
        "objective": {
            "name": task.objective_name,
            "mean": float(obj.mean()),
            "worst": float(obj.min()),
            "best": float(obj.max()),
            "per_run": [round(float(v), 5) for v in obj],
        },
        "regions": regions,
        "criterion": crit,
    }
    if crit is not None:
        out["margin"] = round(criterion_margin(out), 5)
        out["meets_criterion"] = bool(out["margin"] >= 0)
    return out


def evaluate(
    policy: Policy,
    task: Task,
    kind: str,
    runs: int = 100,
    steps: int | None = None,
    seed: int = 0,
    deterministic: bool = False,
) -> tuple[dict[str, Any], TaskRollout]:
    ro = rollout(policy, task, runs, steps, seed, deterministic)
    crit = None if kind == "unconstrained" else criterion(task, kind)
    return summarize(ro, task, crit), ro


def log_row(summary: dict[str, Any]) -> dict[str, float]:
    """A training log's columns: objective mean/worst, per requirement mean/worst/final lambda."""
    o = summary["objective"]
    row = {"objective_mean": round(o["mean"], 4), "objective_worst": round(o["worst"], 4)}
    for name, r in summary["regions"].items():
        row[f"{name}_mean"] = round(r["mean"], 4)
        row[f"{name}_worst"] = round(r["worst"], 4)
        row[f"{name}_lambda_final_mean"] = round(r["lambda_final_mean"], 3)
    return row
