"""Expert demonstrations for distillation: loading and checking bags, the arrays both learners
train on, the direction-bin action, and the imitation JS under the demos' own protocol. No ROS.

One path for both lambda-free policy kinds: ``gail.py`` (memoryless pi(s)) and ``recurrent.py``
(pi over the pose history) load demos with :func:`load_demos`, hold them as :class:`Demos`, and
are judged with :func:`imitation_js`.

**Imitation JS.** The demos are runs of their own length L from uniform starts with lambda_0 = 0,
which is not the evaluation protocol (100 runs x 5,000 steps), so their occupancy differs from
the evaluation's. A learner is therefore judged against the demos *under the demos' protocol*:
n runs of L steps from uniform starts, against n demo runs, with the yardstick of the same
sample size, two disjoint sets of n demo runs (even and odd runs). JS on a 50 x 50 histogram is
biased upward by small samples, so only equal sizes compare (``../shared/findings``: 100 runs
against the demos 0.0047, 1,000 against 1,000 0.0011).
"""

from __future__ import annotations

import json
from dataclasses import fields
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy
from acrl_sim.bag import Transitions, read_bag
from acrl_sim.envs import make_observation
from acrl_sim.world import TaskConfig, World
from dual_updater.dual import dual_trajectory
from gail_trainer.report.evaluation import (
    criterion_margin,
    evaluate,
    log_columns,
    occupancy_js,
    rollout,
)

#: the imitation criterion: JS(learner, demos) <= JS_FACTOR x the demos' split-half JS
JS_FACTOR = 2.0


class Demos:
    """Expert (state, applied unit action) pairs, with the burn-in of every run dropped."""

    def __init__(self, tr: Transitions, task: TaskConfig, burn_in: int = 0) -> None:
        keep = tr.step >= burn_in
        if not keep.any():
            raise ValueError(f"burn_in {burn_in} drops every step (runs are shorter)")
        self.states = tr.states[keep].astype(np.float64)
        a = tr.actions[keep].astype(np.float64)
        self.actions = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
        self.obs = make_observation(task, self.states, None)
        self.lambdas = tr.lambdas[keep].astype(np.float64)
        self.lambda_scale = task.augmentation.lambda_scale
        self.run = tr.run[keep]
        self.step = tr.step[keep]
        self.rewards = tr.rewards[keep]
        self.runs = int(len(np.unique(self.run)))
        self.burn_in = burn_in
        self.steps_per_run = int(tr.step.max()) + 1 - burn_in

    def __len__(self) -> int:
        return len(self.states)

    def run_halves(self, max_runs: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The run ids of the even and of the odd runs, equally many (at most ``max_runs``)."""
        ids = np.unique(self.run)
        n = len(ids) // 2 if max_runs is None else min(len(ids) // 2, max_runs)
        return ids[::2][:n], ids[1::2][:n]


def direction_bins(actions: np.ndarray, k: int) -> np.ndarray:
    """The bin index in ``[0, k)`` of unit directions ``(N, 2)`` (bin j covers
    ``[j, j + 1) * 2 pi / k``)."""
    theta = np.mod(np.arctan2(actions[:, 1], actions[:, 0]), 2 * np.pi)
    return np.minimum((theta / (2 * np.pi / k)).astype(np.int64), k - 1)


def bin_directions(bins: np.ndarray, jitter: np.ndarray, k: int) -> np.ndarray:
    """Unit directions at angle ``(bin + jitter) * 2 pi / k``, jitter in ``[0, 1)``."""
    theta = (np.asarray(bins, dtype=np.float64) + jitter) * (2 * np.pi / k)
    return np.stack([np.cos(theta), np.sin(theta)], axis=-1)


class BinnedActions:
    """A policy whose every action is put into ``k`` direction bins and redrawn uniformly
    within its bin: the action form of both lambda-free learners applied to ``policy`` (the
    expert). Its imitation JS is the floor that action form sets: no K-bin policy imitates the
    expert better than the expert itself does through the same bins
    (``bench/distill_recurrent.py`` prints it)."""

    def __init__(self, policy: Policy, k: int) -> None:
        self.policy, self.k = policy, k
        self.is_expert = policy.is_expert
        self.is_recurrent = False

    def act(self, s, lam, rng, deterministic: bool = False) -> np.ndarray:
        a = self.policy.act(s, lam, rng, deterministic)
        return bin_directions(direction_bins(a, self.k), rng.random(len(a)), self.k)


class DemoError(ValueError):
    """Demonstrations that cannot be used; the message names the bag and the problem."""


def check_demos(tr: Transitions, task: TaskConfig, path: str | Path) -> None:
    """Raise :class:`DemoError` unless ``tr`` holds expert steps of ``task``."""
    kind = tr.custom_data.get("acrl.policy_kind")
    if kind is not None and kind != "expert":
        raise DemoError(f"{path}: recorded from a {kind} policy, GAIL needs expert demonstrations")
    if "acrl.task" in tr.custom_data:
        recorded = json.loads(tr.custom_data["acrl.task"])
        if recorded != task.to_dict():
            diff = sorted(
                k
                for k in set(recorded) | set(task.to_dict())
                if recorded.get(k) != task.to_dict().get(k)
            )
            raise DemoError(f"{path}: made with a different task config (differs in {diff})")
    if tr.region_labels and tr.region_labels != task.region_names:
        raise DemoError(f"{path}: regions {tr.region_labels}, the task has {task.region_names}")
    check_values(tr, task, path)
    world = World(task)
    expected = world.constraint_rewards(tr.states)
    wrong = np.flatnonzero((expected != tr.rewards).any(axis=1))
    if len(wrong):
        raise DemoError(
            f"{path}: {len(wrong)} of {len(tr)} recorded region rewards disagree with this task's "
            f"regions (first at step {wrong[0]}): made with a different task config"
        )
    ok = np.flatnonzero(~tr.done)
    moved = world.step(tr.states[ok], tr.actions[ok])
    off = np.flatnonzero(np.abs(moved - tr.next_states[ok]).max(axis=1) > 1e-4)
    if len(off):
        raise DemoError(
            f"{path}: /acrl/pose: s' != clip(s + step * a) after {_where(tr, ok[off[0]])}: "
            "different dynamics"
        )
    if (tr.lambdas == 0).all() and len(tr) > 100:
        raise DemoError(f"{path}: lambda is 0 throughout: no dual updater, not an expert run")


def _where(tr: Transitions, i: int) -> str:
    return f"run {int(tr.run[i])} step {int(tr.step[i])}"


def check_values(tr: Transitions, task: TaskConfig, path: str | Path) -> None:
    """The values a trainer relies on, each failure one line naming the topic and the first bad
    step: everything finite, lambda >= 0, unit actions, states inside the square and, for a bag
    that says it comes from this task's graph (``acrl.task``), lambda as Algorithm 2 makes it
    from the recorded rewards, run by run from lambda_0 = 0."""
    for topic, values in (
        ("/acrl/pose", tr.states),
        ("/acrl/action", tr.actions),
        ("/acrl/lambda", tr.lambdas),
        ("/acrl/constraint_rewards", tr.rewards),
    ):
        bad = np.flatnonzero(~np.isfinite(values).all(axis=1))
        if len(bad):
            raise DemoError(f"{path}: {topic}: non-finite value at {_where(tr, bad[0])}")
    checks = (
        ("/acrl/lambda", (tr.lambdas < 0).any(axis=1), "negative multiplier"),
        (
            "/acrl/action",
            np.abs(np.linalg.norm(tr.actions, axis=1) - 1.0) > 1e-6,
            "action not of unit length",
        ),
        (
            "/acrl/pose",
            ((tr.states < 0) | (tr.states > task.size)).any(axis=1),
            f"state outside the square [0, {task.size:g}]^2",
        ),
    )
    for topic, bad, what in checks:
        if bad.any():
            raise DemoError(f"{path}: {topic}: {what} at {_where(tr, np.flatnonzero(bad)[0])}")
    if "acrl.task" not in tr.custom_data:
        return
    starts = np.flatnonzero(tr.step == 0)
    lengths = np.diff(np.append(starts, len(tr)))
    offline = np.empty_like(tr.lambdas)
    for length in np.unique(lengths):  # runs of one length in one batch
        idx = starts[lengths == length][:, None] + np.arange(length)  # (runs, T)
        r = tr.rewards[idx].transpose(1, 0, 2)  # (T, runs, m)
        lam = dual_trajectory(r, task.requirements, task.dual.eta, task.dual.epoch)
        offline[idx] = lam.transpose(1, 0, 2)
    err = np.abs(offline - tr.lambdas).max(axis=1)
    bad = np.flatnonzero(err > 1e-6 * (1.0 + np.abs(offline).max(axis=1)))
    if len(bad):
        raise DemoError(
            f"{path}: /acrl/lambda: not Algorithm 2 on the recorded rewards at "
            f"{_where(tr, bad[0])} (off by {err[bad[0]]:.3g})"
        )


def load_demos(paths: list[str], task: TaskConfig) -> Transitions:
    """Read and check every bag; concatenate them (run ids kept distinct)."""
    parts: list[Transitions] = []
    for p in paths:
        tr = read_bag(p, task.num_regions)
        check_demos(tr, task, p)
        parts.append(tr)
    if len(parts) == 1:
        return parts[0]
    offset, runs = 0, []
    for tr in parts:
        runs.append(tr.run + offset)
        offset += int(tr.run.max()) + 1
    arrays = {
        f.name: np.concatenate([getattr(tr, f.name) for tr in parts])
        for f in fields(Transitions)
        if f.name not in ("region_labels", "custom_data", "run")
    }
    return Transitions(
        **arrays,
        run=np.concatenate(runs),
        region_labels=parts[0].region_labels,
        custom_data=parts[0].custom_data,
    )


def imitation_js(
    policy: Policy, task: TaskConfig, demos: Demos, seed: int, max_runs: int = 1000
) -> dict[str, Any]:
    """The learner's occupancy against the demos under the demos' protocol, with the yardstick
    of the same sample size (see the module docstring)."""
    half_a, half_b = demos.run_halves(max_runs)
    runs = len(half_a)
    ro = rollout(policy, task, runs, demos.burn_in + demos.steps_per_run, seed=seed)
    a = demos.states[np.isin(demos.run, half_a)]
    b = demos.states[np.isin(demos.run, half_b)]
    split = occupancy_js(a, b, task.size)
    js = occupancy_js(ro.states[demos.burn_in :], b, task.size)
    return {
        "imitation_js": js,
        "demo_split_half_js": split,
        "limit": JS_FACTOR * split,
        "meets_js": bool(js <= JS_FACTOR * split),
        "runs": runs,
        "steps": demos.steps_per_run,
    }


def selection_margin(summary: dict[str, Any], imitation: dict[str, Any]) -> float:
    """How far an evaluation is from failing a distilled criterion, for choosing a checkpoint:
    the smallest time-fraction margin (:func:`criterion_margin`), or a tenth of the imitation
    JS's margin in units of its limit when that is smaller; >= 0: both hold."""
    js_margin = (imitation["limit"] - imitation["imitation_js"]) / max(imitation["limit"], 1e-12)
    return min(criterion_margin(summary), 0.1 * js_margin)


def evaluation_row(
    policy: Policy,
    task: TaskConfig,
    demos: Demos,
    runs: int,
    steps: int,
    js_runs: int,
    seed: int,
    repeats: int = 1,
) -> dict[str, Any]:
    """A training log's evaluation of a lambda-free policy: its kind's criterion under
    Algorithm 2 (``runs`` x ``steps``) with the mean final lambda, the imitation JS (at most
    ``js_runs`` a side), whether both hold, and the :func:`selection_margin`; one flat row.

    ``repeats`` > 1 estimates the same quantities more precisely, for choosing a checkpoint:
    the fractions over ``repeats`` x ``runs`` runs, and the imitation JS as the mean of
    ``repeats`` rollouts of ``js_runs`` runs, each against the same demo half (every term has
    the yardstick's sample size; ``js_to_demos_max`` is the largest)."""
    summary, _ = evaluate(policy, task, runs * repeats, steps, seed=seed)
    ims = [
        imitation_js(policy, task, demos, seed=seed + 1 + r, max_runs=max(1, js_runs))
        for r in range(repeats)
    ]
    js = [im["imitation_js"] for im in ims]
    im = {**ims[0], "imitation_js": float(np.mean(js))}
    im["meets_js"] = bool(im["imitation_js"] <= im["limit"])
    row: dict[str, Any] = log_columns(summary)
    row["js_to_demos"] = round(im["imitation_js"], 5)
    if repeats > 1:
        row["js_to_demos_max"] = round(max(js), 5)
    row["demo_split_half_js"] = round(im["demo_split_half_js"], 5)
    row["meets_criterion"] = bool(summary["meets_criterion"] and im["meets_js"])
    row["margin"] = round(selection_margin(summary, im), 4)
    return row
