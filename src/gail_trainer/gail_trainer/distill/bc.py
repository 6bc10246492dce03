"""Behavioural cloning of the GAIL learner's actor (thesis 2.3): the warm start, and the BC
log-likelihood that the anchor steps between rollouts reuse. No ROS."""

from __future__ import annotations

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy

from acrl_sim.world import TaskConfig
from gail_trainer.distill.demos import Demos, direction_bins
from gail_trainer.distill.learner import TileFeatures, actor_parameters
from gail_trainer.distill.tabular import tabular_imitator

#: behavioural cloning holds out every HOLDOUT-th demo run, to report a held-out NLL
HOLDOUT = 10


def bc_inputs(model: PPO, demos: Demos, k: int):
    """What behavioural cloning of the actor needs: ``log_prob(rows, bins)`` over the demos, the
    demos' bins and the held-out mask (every ``HOLDOUT``-th run, given that many runs)."""
    obs = demos.obs
    extra = model.policy.observation_space.shape[0] - obs.shape[1]  # lambda columns (masked)
    obs = torch.as_tensor(np.pad(obs, ((0, 0), (0, extra))), dtype=torch.float32)
    target = torch.as_tensor(direction_bins(demos.actions, k))
    held = demos.run % HOLDOUT == HOLDOUT - 1 if demos.runs >= HOLDOUT else np.zeros(len(obs), bool)
    return _bc_log_prob(model.policy, obs), target, held


def _bc_log_prob(pol: ActorCriticPolicy, obs: torch.Tensor):
    """``log pi(bin | obs[rows])`` of the actor, as a function of (rows, bins). An actor linear in
    its tiles is evaluated as a sum of T weight columns, the same logits as its dense features
    (SB3's forward), without building them."""
    fx = pol.pi_features_extractor
    if isinstance(fx, TileFeatures) and len(pol.mlp_extractor.policy_net) == 0:
        tiles = fx.indices(obs)  # once for all demos: (N, T)
        lin = pol.action_net

        def linear_tiles(rows: torch.Tensor, bins: torch.Tensor) -> torch.Tensor:
            logits = lin.weight.T[tiles[rows]].sum(dim=1) + lin.bias
            return torch.distributions.Categorical(logits=logits).log_prob(bins)

        return linear_tiles
    return lambda rows, bins: pol.get_distribution(obs[rows]).log_prob(bins)


def bc_warm_start(
    model: PPO,
    demos: Demos,
    k: int,
    epochs: int,
    batch_size: int,
    lr: float,
    seed: int,
    task: TaskConfig | None = None,
) -> dict[str, float]:
    """Behavioural cloning of the policy head: maximise log pi(bin(a_E) | s_E) (thesis 2.3).

    With at least ``HOLDOUT`` demo runs, every ``HOLDOUT``-th run is held out: the report has the
    learner's held-out NLL and, given ``task``, that of the tabular imitator counted from the
    same training runs (the memoryless bound's fit, :mod:`tabular`), on the same split."""
    log_prob, target, held = bc_inputs(model, demos, k)
    fit = np.flatnonzero(~held)
    opt = torch.optim.Adam(actor_parameters(model), lr=lr)
    gen = torch.Generator().manual_seed(seed)
    n = len(fit)
    loss = torch.tensor(0.0)
    for _ in range(epochs):
        perm = torch.as_tensor(fit)[torch.randperm(n, generator=gen)]
        for i in range(0, n, batch_size):
            idx = perm[i : i + batch_size]
            logp = log_prob(idx, target[idx])
            loss = -logp.mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    out = {"bc_final_nll": float(loss.detach()), "bc_uniform_nll": float(np.log(k))}
    if held.any():
        test = np.flatnonzero(held)
        with torch.no_grad():
            test_t = torch.as_tensor(test)
            nll = [
                -log_prob(test_t[i : i + 8192], target[test_t[i : i + 8192]])
                for i in range(0, len(test), 8192)
            ]
        out["heldout_transitions"] = int(len(test))
        out["bc_heldout_nll"] = round(float(torch.cat(nll).mean()), 5)
        if task is not None:
            table = tabular_imitator(demos.states[fit], demos.actions[fit], task, bins=k)
            out["table_heldout_nll"] = round(table.nll(demos.states[test], demos.actions[test]), 5)
    return out
