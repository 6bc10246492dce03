"""Task policies in the policy file: a network over a task's features with the task's action box
as output (``task_api`` in the metadata). No ROS, no torch.

:func:`load_task_policy` checks a file against the task it is to drive: the task's name, its
features, constraints and action box, and the task config it was trained on (the requirements
and the dual step may differ, as for the thesis task's files).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import (
    Policy,
    PolicyFileError,
    load_policy,
    make_metadata,
    observation_layout,
)
from acrl_sim.tasks.api import Task


def task_api(task: Task) -> dict[str, Any]:
    return {
        "name": task.name,
        "features": list(task.feature_names),
        "action_names": list(task.action_names),
        "action_low": task.action_low.tolist(),
        "action_high": task.action_high.tolist(),
    }


def _geometry(config: dict[str, Any]) -> dict[str, Any]:
    """What a policy depends on: everything but the requirements and the dual step."""
    return {k: v for k, v in config.items() if k not in ("requirements", "dual", "run_steps")}


def make_task_policy(
    kind: str,
    task: Task,
    arch: dict[str, Any],
    weights: dict[str, np.ndarray],
    extra: dict[str, Any] | None = None,
) -> Policy:
    meta = make_metadata(
        kind,
        list(task.constraint_names),
        {**arch, "action_dim": task.action_dim},
        1.0,
        task.spec.lambda_scale,
        {"task": task.to_dict(), "task_api": task_api(task), **(extra or {})},
    )
    meta["observation"]["layout"] = observation_layout(
        list(task.constraint_names), kind == "expert", list(task.feature_names)
    )
    return Policy(meta, weights)


def load_task_policy(path: str | Path, task: Task) -> Policy:
    """Load a task policy and check that it fits ``task``; :class:`PolicyFileError` if not."""
    policy = load_policy(path, num_regions=task.num_constraints)
    api = policy.metadata.get("task_api")
    if api is None:
        raise PolicyFileError(f"{path}: not a task policy (no task_api): a thesis-pipeline file")
    want = task_api(task)
    diff = [k for k in want if api.get(k) != want[k]]
    made = policy.metadata.get("task", {})
    if not diff and _geometry(made) != _geometry(task.to_dict()):
        diff = ["task config"]
    if diff:
        raise PolicyFileError(f"{path}: made for another task: its {', '.join(diff)} differ")
    return policy
