"""Which GAIL checkpoint to stop at or export: the criterion with a margin, and confirmation
on fresh, paired seeds. No ROS."""

from __future__ import annotations

from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy
from acrl_sim.world import TaskConfig
from gail_trainer.distill.demos import Demos, evaluation_row


def meets_with_margin(row: dict[str, Any], margin: float) -> bool:
    """An evaluation row meets the criterion with at least ``margin`` of selection margin (a
    fresh judgement of the same policy moves its margin by about 0.016: docs/experiments)."""
    return bool(row["meets_criterion"] and row["margin"] >= margin)


#: the seed of the confirming evaluations (the periodic ones use 10,000 + their index)
CONFIRM_SEED = 20_000


def confirm(cfg: dict[str, Any], task: TaskConfig, demos: Demos, policy: Policy) -> dict[str, Any]:
    """An evaluation row of ``policy`` on the confirming seeds, ``confirm_repeats`` times the
    periodic evaluation's sample (the same seeds for every checkpoint: paired)."""
    return evaluation_row(
        policy,
        task,
        demos,
        cfg["eval_runs"],
        cfg["eval_steps"],
        cfg["js_runs"],
        CONFIRM_SEED,
        repeats=cfg["confirm_repeats"],
    )


def select_checkpoint(
    cfg: dict[str, Any],
    task: TaskConfig,
    demos: Demos,
    checkpoints: list[tuple[dict[str, Any], dict[str, np.ndarray]]],
    metadata: dict[str, Any],
) -> tuple[int, list[dict[str, Any]]]:
    """Which evaluated checkpoint to export (``keep_best``), and the rows that chose it.

    One evaluation's margin is noisy: between seeds, one policy's 100-run mean fraction moves
    by a few hundredths and its imitation JS by a fifth of the limit, so the best of several
    single evaluations is biased upward, and was judged worse than its start in one seed of
    three. So the ``confirm_top`` best by their own evaluation, and the start (checkpoint 0)
    always, are evaluated again, all on the same fresh seeds (paired): ``confirm_repeats`` x
    ``eval_runs`` runs for the fractions, the mean of ``confirm_repeats`` imitation JS
    rollouts. The best margin there is exported; a tie keeps the earlier, the start first.
    ``confirm_repeats`` 0: the best single evaluation, no confirmation rows."""
    best = max(range(len(checkpoints)), key=lambda i: checkpoints[i][0]["margin"])
    if cfg["confirm_repeats"] <= 0:
        return best, []
    by_margin = sorted(range(len(checkpoints)), key=lambda i: -checkpoints[i][0]["margin"])
    rows = []
    for i in sorted({0, *by_margin[: cfg["confirm_top"]]}):
        row, weights = checkpoints[i]
        rows.append(
            {"checkpoint": i, "env_steps": row["env_steps"], "evaluated_margin": row["margin"]}
            | confirm(cfg, task, demos, Policy(metadata, weights))
        )
    pick = max(range(len(rows)), key=lambda j: rows[j]["margin"])  # the first of equals
    return rows[pick]["checkpoint"], rows
