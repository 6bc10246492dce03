"""The GAIL discriminator D(s, a): its inputs, its loss and training, and the learner's reward
from it. No ROS.

**What it sees.** The position s / size and the unit direction the simulator applies: the
expert's recorded unit action, and for the learner the bin angle plus its uniform jitter
(continuous, unit length, like the expert's). Anything else (a bin index, an unnormalised
network output) lets it separate the two by form, not behaviour. Optionally also lambda
(``disc_sees_lambda``) and the step of the run (``disc_sees_time``).

**Reward.** D = sigmoid(logit) is the probability that (s, a) is the expert's. ``reward_form``:
``gail`` gives r = -log(1 - D) (Ho & Ermon's cost log D_learner, negated); ``logit`` gives
r = log D - log(1 - D), the log density ratio estimate (its expected sum is -KL(rho_pi||rho_E)).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from acrl_policy.features import tile_count, tile_indices
from acrl_policy.policy_file import Policy
from gail_trainer.distill.demos import Demos, bin_directions
from gail_trainer.distill.tabular import direction_nll


class Discriminator(torch.nn.Module):
    """D(s, a) as a logit: positive = expert. Inputs standardised with the expert's statistics
    when ``normalize`` (fixed buffers, saved with the module). With ``tiles`` (``{"tilings",
    "cells"}``), the first layer also reads the tile coding of the position (the learner's
    features, :func:`tile_indices` of the scaled position in the first two input columns): a
    sum of one learned row per active tile, added to the first layer's affine map of the
    inputs, so D can resolve the disc edges as finely as the learner can move them."""

    def __init__(
        self,
        expert_inputs: np.ndarray,
        hidden: list[int],
        normalize: bool = True,
        tiles: dict[str, int] | None = None,
    ) -> None:
        super().__init__()
        dim = expert_inputs.shape[1]
        mean = expert_inputs.mean(0) if normalize else np.zeros(dim)
        std = expert_inputs.std(0) + 1e-6 if normalize else np.ones(dim)
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer("std", torch.as_tensor(std, dtype=torch.float32))
        if tiles is not None and not hidden:
            raise ValueError("a tile discriminator needs a hidden layer (disc_net_arch)")
        self.tiles, self.embed = tiles, None
        if tiles is not None:
            self.embed = torch.nn.EmbeddingBag(tile_count(tiles), hidden[0], mode="sum")
            torch.nn.init.normal_(self.embed.weight, std=0.1)
        sizes = [dim, *hidden]
        self.layers = torch.nn.ModuleList(
            torch.nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )
        self.out = torch.nn.Linear(sizes[-1], 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = (x - self.mean) / self.std
        for i, layer in enumerate(self.layers):
            h = layer(h)
            if i == 0 and self.embed is not None:
                pos = x[:, :2].detach().numpy()  # piecewise constant in x: no gradient
                idx = tile_indices(pos, self.tiles["tilings"], self.tiles["cells"])
                h = h + self.embed(torch.from_numpy(idx))
            h = torch.relu(h)
        return self.out(h).squeeze(-1)


def disc_inputs(
    obs: np.ndarray,
    actions: np.ndarray | None,
    lambdas: np.ndarray | None,
    lambda_scale: float = 10.0,
    steps: np.ndarray | None = None,
    run_steps: int = 1,
) -> torch.Tensor:
    """The discriminator input ``[x / size, y / size]``, then ``a_x, a_y`` unless ``actions``
    is None (a state-only discriminator), then ``lambda_i / lambda_scale`` if given, then the
    step of the run ``t / run_steps`` if ``steps`` is given."""
    cols = [obs] + ([actions] if actions is not None else [])
    cols += [np.asarray(lambdas) / lambda_scale] if lambdas is not None else []
    cols += [np.asarray(steps, dtype=np.float64)[:, None] / run_steps] if steps is not None else []
    return torch.as_tensor(np.concatenate(cols, axis=1), dtype=torch.float32)


def discriminator_loss(
    disc: Discriminator, expert: torch.Tensor, learner: torch.Tensor, grad_penalty: float
) -> tuple[torch.Tensor, float]:
    """Binary cross-entropy (expert = 1, learner = 0) plus a zero-centred gradient penalty on
    points between the two batches; returns the loss and the batch accuracy."""
    le, ll = disc(expert), disc(learner)
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    loss = bce(le, torch.ones_like(le)) + bce(ll, torch.zeros_like(ll))
    if grad_penalty > 0:
        eps = torch.rand(len(expert), 1)
        mix = (eps * expert + (1 - eps) * learner).requires_grad_(True)
        (g,) = torch.autograd.grad(disc(mix).sum(), mix, create_graph=True)
        loss = loss + grad_penalty * (g.pow(2).sum(1)).mean()
    acc = 0.5 * ((le > 0).float().mean() + (ll < 0).float().mean())
    return loss, float(acc)


def train_discriminator(
    disc: Discriminator,
    opt: torch.optim.Optimizer,
    expert: torch.Tensor,
    learner: torch.Tensor,
    updates: int,
    batch_size: int,
    grad_penalty: float,
    gen: torch.Generator,
) -> dict[str, float]:
    """``updates`` minibatch steps with equal expert and learner batches."""
    losses, accs = [], []
    for _ in range(updates):
        ie = torch.randint(len(expert), (batch_size,), generator=gen)
        il = torch.randint(len(learner), (batch_size,), generator=gen)
        loss, acc = discriminator_loss(disc, expert[ie], learner[il], grad_penalty)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        accs.append(acc)
    return {"disc_loss": float(np.mean(losses)), "disc_accuracy": float(np.mean(accs))}


def expert_inputs(demos: Demos, cfg: dict[str, Any]) -> torch.Tensor:
    """The discriminator inputs of the demonstrations."""
    lam = demos.lambdas if cfg["disc_sees_lambda"] else None
    act = demos.actions if cfg["disc_sees_action"] else None
    steps = demos.step if cfg["disc_sees_time"] else None
    return disc_inputs(demos.obs, act, lam, demos.lambda_scale, steps, demos.steps_per_run)


def make_reward_fn(
    disc: Discriminator,
    form: str,
    lambda_scale: float | None,
    sees_action: bool = True,
    run_steps: int | None = None,
):
    """The learner's reward from D's logit: ``gail`` -log(1 - D) = softplus(logit), or ``logit``;
    ``lambda_scale`` None: D does not see lambda; ``run_steps`` None: nor the episode step."""
    if form not in ("gail", "logit"):
        raise ValueError(f"reward_form {form!r}: expected gail or logit")

    def reward(obs: np.ndarray, actions, lambdas, steps: np.ndarray) -> np.ndarray:
        lam = None if lambda_scale is None else lambdas
        t = None if run_steps is None else steps
        with torch.no_grad():
            act = actions if sees_action else None
            logit = disc(disc_inputs(obs, act, lam, lambda_scale or 1.0, t, run_steps or 1))
            r = torch.nn.functional.softplus(logit) if form == "gail" else logit
        return r.numpy()

    return reward


def direction_alignment(
    disc: Discriminator, policy: Policy, demos: Demos, cfg: dict[str, Any], n: int = 20_000
) -> dict[str, float]:
    """The learner's directions outside every region, and what D's reward says about them, at
    up to ``n`` demonstrated steps outside (a fixed sample).

    ``outside_direction_nll``: the expert's direction bins under the learner (log K: uniform).
    ``outside_d_margin``: D's logit for the expert's direction above its mean over the K bin
    centres. ``outside_policy_d_margin``: the learner's expected logit, sum_k pi_k D(s, bin k),
    above that mean. Read with D near its optimum, logit = log rho_E(s, a) / rho_pi(s, a): the
    first margin is then 0 when the learner's directions are the expert's and grows with their
    difference (D rates the expert's higher: the reward points the right way); the second is 0
    for a uniform learner and for the expert's directions, positive when the learner favours
    the directions D rates high and negative when it favours those D rates low (near D's
    optimum, those it takes more often than the expert). NaN where D does not see the action."""
    outside = np.flatnonzero(demos.rewards.sum(axis=1) == 0)
    rows = outside[np.random.default_rng(0).permutation(len(outside))[:n]]
    out = {"outside_direction_nll": float("nan")}
    out["outside_d_margin"] = out["outside_policy_d_margin"] = float("nan")
    if not len(rows):
        return out
    out["outside_direction_nll"] = float(
        direction_nll(policy, demos.states[rows], demos.actions[rows]).mean()
    )
    if not cfg["disc_sees_action"]:
        return out
    lam = demos.lambdas[rows] if cfg["disc_sees_lambda"] else None
    steps = demos.step[rows] if cfg["disc_sees_time"] else None
    k = cfg["directions"]

    def logits(actions: np.ndarray) -> np.ndarray:
        x = disc_inputs(
            demos.obs[rows], actions, lam, demos.lambda_scale, steps, demos.steps_per_run
        )
        with torch.no_grad():
            return disc(x).numpy().astype(np.float64)

    centres = np.full(len(rows), 0.5)
    per_bin = np.stack(
        [logits(bin_directions(np.full(len(rows), j), centres, k)) for j in range(k)], 1
    )
    mean = per_bin.mean(axis=1)
    probs = policy.direction_probabilities(policy.observe(demos.states[rows]))
    out["outside_d_margin"] = float((logits(demos.actions[rows]) - mean).mean())
    out["outside_policy_d_margin"] = float(((probs * per_bin).sum(axis=1) - mean).mean())
    return out
