"""The SB3 SAC actor of a task learner as a task policy (``squashed_gaussian_mlp``)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from acrl_policy.policy_file import Policy
from acrl_policy.task_policy import make_task_policy
from acrl_sim.tasks.api import Task


def sac_policy(model, task: Task, kind: str, extra: dict[str, Any] | None = None) -> Policy:
    """The SB3 SAC actor as a task policy (``squashed_gaussian_mlp``)."""
    actor = model.policy.actor
    hidden = [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)]
    weights: dict[str, np.ndarray] = {}

    def put(name: str, lin: torch.nn.Linear) -> None:
        weights[f"{name}.weight"] = lin.weight.detach().cpu().numpy().astype(np.float64)
        weights[f"{name}.bias"] = lin.bias.detach().cpu().numpy().astype(np.float64)

    for k, lin in enumerate(hidden):
        put(f"hidden.{k}", lin)
    put("mu", actor.mu)
    put("log_std", actor.log_std)
    arch = {
        "type": "squashed_gaussian_mlp",
        "activation": "relu",
        "hidden": [lin.out_features for lin in hidden],
        "obs_dim": hidden[0].in_features,
    }
    return make_task_policy(kind, task, arch, weights, extra)
