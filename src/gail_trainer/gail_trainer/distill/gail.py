"""GAIL (thesis Algorithm 3): distil expert demonstrations into a plain policy pi(s). No ROS.

Reads top to bottom: demonstrations -> the learner's policy class and environment -> the
discriminator -> behavioural-cloning warm start -> the adversarial loop (SB3 PPO rollouts
rewarded by the discriminator, discriminator updates between rollouts) -> periodic evaluation
under Algorithm 2 -> export to the policy file format.

**Policy class.** The expert acts on (s, lambda); pi(s) cannot see lambda, so at one position the
expert heads for either region depending on lambda: its action distribution given s alone is
multimodal. A memoryless stochastic policy reproduces the expert's state-action occupancy when
pi(a|s) = rho_E(s, a) / rho_E(s) (the stationary distribution of the induced chain is rho_E(s)),
and that is all the time-in-region constraints depend on; but a Gaussian cannot represent a
two-headed pi(a|s), it averages the heads into "stay between the regions". The learner is
therefore a **categorical distribution over K direction bins** (``directions``, default 16),
with the angle uniform within the chosen bin: any distribution over directions up to the bin
width, multimodal included. This is ``categorical_direction_mlp`` in the policy file.

**Features.** The time in a region is set by the rare choices that leave it, at the disc edges,
and the stationary occupancy amplifies small errors there: an MLP on (x, y) with a better
held-out NLL than the tabular imitator still missed the occupancy. The default learner is
therefore local: its logits are linear in a **tile coding** of the position (``tilings`` grids
of ``tile_cells`` cells a side, each shifted; ``position_tiles`` in the policy file), which
puts a tile boundary every 0.1 and generalises across the shifted grids. BC
on it is a convex fit; its held-out NLL is reported beside the tabular imitator's on the same
split (every ``HOLDOUT``-th demo run held out). ``tilings: 0`` is the MLP learner.

**What the discriminator sees.** D(s, a) gets the position s / size and the unit direction the
simulator applies: the expert's recorded unit action, and for the learner the bin angle plus
its uniform jitter (continuous, unit length, like the expert's). Feeding it anything else (a
bin index, an unnormalised network output) lets it separate the two by form, not behaviour.

**Reward.** D = sigmoid(logit) is the probability that (s, a) is the expert's. ``reward_form``:
``gail`` gives r = -log(1 - D) (Ho & Ermon's cost log D_learner, negated); ``logit`` gives
r = log D - log(1 - D), the log density ratio estimate (its expected sum is -KL(rho_pi||rho_E)).

**Against drift.** D's learner side holds the pairs of the last ``disc_replay`` rollouts (a
smoother estimate of the learner's occupancy than one rollout), and ``bc_anchor_updates`` BC
minibatch steps after every rollout keep the actor where the demos put it unless D's reward
consistently says otherwise.

**Occupancy.** Demonstrations start at lambda = 0 from uniform positions, so their first steps hold
the expert's calibration transient; ``burn_in`` drops that many steps of every demo run. The
learner's episodes start from a demonstrated state with probability ``reset_from_demos``
(so it practises where the expert spends its time) and uniformly otherwise (so it also knows
the way in from anywhere, as evaluation starts uniformly).

**Options beyond the thesis.** ``disc_sees_lambda``: D(s, a, lambda) with lambda from the dual
dynamics of the learner's own run (Algorithm 2 on its r_i; the demos record the expert's).
Matching the occupancy of (s, a, lambda) asks for the expert's *timing*: a learner that
lingers in one region drives the other lambda beyond anything the expert shows.
``disc_sees_time``: D(s, a, t / run length), the step of the run (the demos' and the learner's
episode's, which must then be the same steps): the learner must match each phase of a run, not
only their sum. ``critic_sees_lambda``: the value network also sees lambda (the actor still
sees s only: :class:`PositionActorPolicy`), since the reward depends on it.

**Training controls.** ``gamma_knots`` (:func:`discount_at`) changes the discount during
training; ``rollout_stats`` logs the learner's time and D's reward per region per rollout to
TensorBoard; ``average_from`` evaluates and exports a moving average of the actor's weights
instead of the last learner. With ``stop_on_criterion`` training ends at the first evaluation
that meets the criterion and whose confirmation on the confirming seeds meets it too, both by
a ``stop_margin``; that checkpoint is exported and ``total_steps`` is a budget. An evaluation
sits between an update and the next rollout, so its row's ``env_steps`` are the steps its
weights have trained on. ``init_policy`` (profile ``polish``) starts from a distilled pi(s)
file's actor in place of BC. What each achieves, measured: ``docs/distillation.md`` and
``docs/experiments`` (``bench/distill_speed.py``, ``bench/occupancy_bound.py``,
``bench/judgement_spread.py``).
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from acrl_policy.policy_file import (
    Policy,
    PolicyFileError,
    load_policy,
    position_tiles,
    tile_count,
    tile_indices,
)
from acrl_sim.bag import Transitions
from acrl_sim.envs import BatchedVecEnv, make_observation, observation_space
from acrl_sim.world import ConfigError, TaskConfig, World
from dual_updater.dual import DualDynamics
from gail_trainer.distill.demos import Demos, bin_directions, direction_bins, evaluation_row
from gail_trainer.distill.tabular import direction_nll, tabular_imitator
from gail_trainer.expert.train_expert import (
    EvalLog,
    quiet_logger,
    tensorboard_logger,
    torch_mlp_policy,
)
from gail_trainer.threads import set_threads

# -- the learner's environment ----------------------------------------------------------------


class DirectionVecEnv(BatchedVecEnv):
    """The plain task for N learners, batched: action ``Discrete(K)`` (a direction bin), the
    applied direction jittered within the bin, reward ``reward_fn(position obs, applied,
    lambda, step of the episode)``. Each learner's lambda follows Algorithm 2 on its own
    constraint rewards (for the discriminator and, with ``observe_lambda``, the critic's
    observation).

    The (position obs, applied action, lambda, episode step) of the current rollout are kept for
    the discriminator (``take_samples``)."""

    def __init__(
        self,
        num_envs: int,
        task: TaskConfig,
        directions: int,
        episode_steps: int,
        demos: Demos,
        reset_from_demos: float,
        seed: int,
        observe_lambda: bool = False,
    ) -> None:
        self.task, self.world = task, World(task)
        self.observe_lambda = observe_lambda
        self.k, self.episode_steps = directions, episode_steps
        self.demos, self.reset_from_demos = demos, reset_from_demos
        self.dual = DualDynamics(task.requirements, task.dual.eta, task.dual.epoch, num_envs)
        self.render_mode = None
        super().__init__(
            num_envs, observation_space(task, observe_lambda), spaces.Discrete(directions)
        )
        self.rng = np.random.default_rng(seed)
        self.states = np.zeros((num_envs, 2))
        self.t = np.zeros(num_envs, dtype=np.int64)
        self._actions = np.zeros(num_envs, dtype=np.int64)
        self.reward_fn = None
        self._obs_log: list[np.ndarray] = []
        self._act_log: list[np.ndarray] = []
        self._lam_log: list[np.ndarray] = []
        self._t_log: list[np.ndarray] = []
        self._in_steps = np.zeros(task.num_regions)  # rollout statistics, see rollout_stats
        self._in_reward = np.zeros(task.num_regions)
        self._counts = np.zeros(3)  # steps; outside every region: steps, reward sum

    def _reset_agents(self, idx: np.ndarray) -> None:
        n = len(idx)
        states = self.world.random_states(self.rng, n)
        lambdas = np.zeros((n, self.task.num_regions))
        from_demos = self.rng.random(n) < self.reset_from_demos
        if from_demos.any():
            pick = self.rng.integers(len(self.demos), size=int(from_demos.sum()))
            states[from_demos] = self.demos.states[pick]
            lambdas[from_demos] = self.demos.lambdas[pick]
        self.states[idx] = states
        self.dual.reset_runs(idx, lambdas)
        self.t[idx] = 0

    def _obs(self) -> np.ndarray:
        lam = self.dual.lambdas if self.observe_lambda else None
        return make_observation(self.task, self.states, lam)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def step_wait(self):
        obs = make_observation(self.task, self.states, None)
        applied = bin_directions(self._actions, self.rng.random(self.num_envs), self.k)
        lam = self.dual.lambdas.copy()  # in force at this step, as recorded in the demos
        rewards = (
            self.reward_fn(obs, applied, lam, self.t) if self.reward_fn else np.zeros(self.num_envs)
        ).astype(np.float32)
        self._obs_log.append(obs)
        self._act_log.append(applied)
        self._lam_log.append(lam)
        self._t_log.append(self.t.copy())
        inside = self.world.constraint_rewards(self.states)
        self._in_steps += inside.sum(0)
        self._in_reward += rewards @ inside
        out = ~inside.any(axis=1)
        self._counts += (self.num_envs, out.sum(), float(rewards[out].sum()))
        self.dual.step(inside)
        self.states = self.world.step(self.states, applied)
        self.t += 1
        dones = self.t >= self.episode_steps
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        obs = self._end_episodes(dones, infos)
        return obs, rewards, dones, infos

    def rollout_stats(self) -> dict[str, float]:
        """Since the last call: the learner's time fraction in each region and its mean reward
        there and outside every region (the discriminator's view of where it is over- or
        under-represented), for the training curves."""
        steps, outside, reward = self._counts
        out: dict[str, float] = {}
        for i, name in enumerate(self.task.region_names):
            out[f"rollout_fraction_{name}"] = self._in_steps[i] / max(steps, 1.0)
            out[f"rollout_reward_{name}"] = self._in_reward[i] / max(self._in_steps[i], 1.0)
        out["rollout_reward_outside"] = reward / max(outside, 1.0)
        self._in_steps[:], self._in_reward[:], self._counts[:] = 0.0, 0.0, 0.0
        return out

    def take_samples(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The (observation, applied action, lambda, episode step) since the last call."""
        logs = (self._obs_log, self._act_log, self._lam_log, self._t_log)
        out = tuple(np.concatenate(x) for x in logs)
        self._obs_log, self._act_log, self._lam_log, self._t_log = [], [], [], []
        return out


# -- the discriminator ------------------------------------------------------------------------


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


# -- the learner ------------------------------------------------------------------------------


class PositionOnly(BaseFeaturesExtractor):
    """Zeroes every input but x, y: the actor of :class:`PositionActorPolicy` is pi(s)."""

    def __init__(self, observation_space: spaces.Box) -> None:
        dim = int(np.prod(observation_space.shape))
        super().__init__(observation_space, dim)
        mask = torch.zeros(dim)
        mask[:2] = 1.0
        self.register_buffer("mask", mask)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return obs * self.mask


class TileFeatures(BaseFeaturesExtractor):
    """The tile coding of the position (``position_tiles`` of the policy file, the same
    function): the input of a ``categorical_direction_mlp`` with ``position_tiles``."""

    def __init__(self, observation_space: spaces.Box, tilings: int, cells: int) -> None:
        self.tilings, self.cells = tilings, cells
        super().__init__(observation_space, tile_count({"tilings": tilings, "cells": cells}))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        tiles = position_tiles(obs[:, :2].detach().cpu().numpy(), self.tilings, self.cells)
        return torch.as_tensor(tiles, dtype=obs.dtype)

    def indices(self, obs: torch.Tensor) -> torch.Tensor:
        """The active tile of every grid, ``(N, T)``: the same features, as indices."""
        idx = tile_indices(obs[:, :2].detach().cpu().numpy(), self.tilings, self.cells)
        return torch.as_tensor(idx)


class PositionActorPolicy(ActorCriticPolicy):
    """Asymmetric actor-critic: the actor sees the position only, the critic also the run's
    lambda (the discriminator's reward depends on it, so values without it are noisy)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.update(features_extractor_class=PositionOnly, share_features_extractor=False)
        super().__init__(*args, **kwargs)
        self.vf_features_extractor = FlattenExtractor(self.observation_space)


class TileNaturalStep(torch.optim.Adam):
    """Adam for every parameter but the tile-linear actor's weights (``attach``), which take a
    per-state natural-gradient step instead (``actor_step: natural``).

    A minibatch's gradient of the column of tile f is the sum of its samples' gradients over the
    batch size. Adam normalises each weight by its own gradient's size, so a tile seen in every
    minibatch moves by about the rate a step, but one seen in one minibatch in N by about the
    rate over sqrt(N) (its mean gradient is 1/N of its size when seen, its root mean square
    1/sqrt(N)): the rare transit between the discs learns slowest. Here column f's gradient is
    divided by its expected count in a minibatch (from the visits of the rollout being trained
    on, ``set_visits``): the mean gradient of the samples in f, the natural gradient of a
    tabular softmax, so that every state moves as far per rollout whatever its visits. The size
    is normalised as Adam's is, by a second moment shared by the columns a minibatch sees, so
    that the rate keeps Adam's scale."""

    def attach(self, weight: torch.nn.Parameter, batch_size: int) -> None:
        self.natural, self.batch_size = weight, batch_size
        self.per_column = torch.ones(weight.shape[1])
        self.moment = torch.zeros_like(weight)
        self.second, self.steps = 0.0, 0

    def set_visits(self, visits: np.ndarray) -> None:
        """``visits``: the fraction of the last rollout's samples in which each tile is active."""
        expected = np.maximum(np.asarray(visits, dtype=np.float64) * self.batch_size, 1e-9)
        self.per_column = torch.as_tensor(1.0 / expected, dtype=torch.float32)

    @torch.no_grad()
    def step(self, closure=None):
        weight = getattr(self, "natural", None)
        grad = None if weight is None else weight.grad
        if weight is not None:
            weight.grad = None  # Adam skips it
        loss = super().step(closure)
        if grad is None:
            return loss
        beta1, beta2 = self.param_groups[0]["betas"]
        u = grad * self.batch_size * self.per_column  # the mean gradient of each tile's samples
        seen = u.abs().sum(0) > 0
        self.steps += 1
        self.moment.mul_(beta1).add_(u, alpha=1.0 - beta1)
        if seen.any():
            self.second = beta2 * self.second + (1.0 - beta2) * float(u[:, seen].pow(2).mean())
        m_hat = self.moment / (1.0 - beta1**self.steps)
        v_hat = self.second / (1.0 - beta2**self.steps)
        weight.add_(m_hat / (np.sqrt(v_hat) + 1e-8), alpha=-self.param_groups[0]["lr"])
        weight.grad = grad
        return loss


def knots(cfg: dict[str, Any], key: str, start_key: str, what: str, rule: str, valid) -> tuple:
    """``cfg[key]``, a list of ``[step, what]`` pairs, as ``(steps, values)`` arrays with
    ``(0, cfg[start_key])`` first. Malformed, steps not increasing from 0, or values that
    ``valid`` (of the array) refuses: one :class:`ConfigError` naming ``key`` and the ``rule``."""
    pairs = cfg[key]
    try:
        steps = np.array([0.0, *(float(s) for s, _ in pairs)])
        values = np.array([float(cfg[start_key]), *(float(v) for _, v in pairs)])
    except (TypeError, ValueError):
        raise ConfigError(f"{key} {pairs!r}: expected a list of [step, {what}] pairs") from None
    if np.any(np.diff(steps) <= 0) or not valid(values):
        raise ConfigError(f"{key} {pairs!r}: steps must increase from 0 and {rule}")
    return steps, values


def learning_rate_schedule(cfg: dict[str, Any]):
    """PPO's learning rate: ``learning_rate`` throughout, or with ``lr_knots`` (``[[step, rate],
    ...]``, steps increasing) log-linear from ``learning_rate`` at step 0 through each knot's
    rate at its learner step, then held at the last: large steps to learn from nothing, then
    smaller ones where the adversarial fixed point is stable. (SB3 calls it with the progress
    remaining, 1 -> 0, of ``total_steps``; the learner step is recovered from it exactly, by
    rounding, so a step's rate does not depend on the budget. Unrounded, it differed in the
    last bit at a third of the rollouts between budgets of 3M and 4M; the float32 steps did
    not see that difference.) A malformed knot list is a :class:`ConfigError`."""
    if not cfg["lr_knots"]:
        return cfg["learning_rate"]
    positive = lambda r: np.all(np.isfinite(r) & (r > 0))  # noqa: E731
    steps, rates = knots(cfg, "lr_knots", "learning_rate", "rate", "rates be > 0", positive)
    log_rates, total = np.log(rates), float(cfg["total_steps"])

    def rate(remaining: float) -> float:
        step = round((1.0 - remaining) * total)
        return float(np.exp(np.interp(step, steps, log_rates)))

    return rate


def discount_at(cfg: dict[str, Any]):
    """The discount of the rollout that starts at a learner step: ``gamma``, then from each of
    ``gamma_knots`` (``[[step, gamma], ...]``, steps increasing) its gamma, held to the next.
    ``gamma: 0`` first makes the learner myopic: its advantage is D's logit less its mean at
    the position, so it matches the expert's directions where it goes, whatever the occupancy
    (the state's part of the log density ratio is the same for every action there); a later
    knot lets it correct the occupancy. A malformed knot list is a :class:`ConfigError`."""
    unit = lambda g: np.all((g >= 0) & (g <= 1))  # noqa: E731
    steps, gammas = knots(cfg, "gamma_knots", "gamma", "gamma", "each gamma be in [0, 1]", unit)

    def gamma(step: int) -> float:
        return float(gammas[np.searchsorted(steps, step, side="right") - 1])

    return gamma


def check_config(cfg: dict[str, Any], tr: Transitions | None = None) -> None:
    """What a profile cannot say by its types alone, as a :class:`ConfigError`: the rate
    schedule, the natural actor step only for an actor linear in its tiles, a critic that
    sees lambda only without tiles, a discriminator that sees the step of the run only where
    the learner's episodes and the demos' runs are the same steps (from step 0, no demo
    resets, no burn-in, ``episode_steps`` = the demos' run length), the confirmation's
    counts and the stop margin."""
    learning_rate_schedule(cfg)
    discount_at(cfg)
    if cfg["actor_step"] not in ("adam", "natural"):
        raise ConfigError(f"actor_step {cfg['actor_step']!r}: expected adam or natural")
    if cfg["actor_step"] == "natural" and (cfg["tilings"] <= 0 or cfg["actor_net_arch"]):
        raise ConfigError(
            "actor_step natural: the actor must be linear in its tiles (tilings > 0, "
            f"actor_net_arch []), not tilings {cfg['tilings']}, {cfg['actor_net_arch']}"
        )
    if cfg["tilings"] > 0 and cfg["critic_sees_lambda"]:
        raise ConfigError(
            f"critic_sees_lambda: the critic reads the tiles of the position only (tilings "
            f"{cfg['tilings']}); set tilings 0 for a critic that also sees lambda"
        )
    for key in ("confirm_top", "confirm_repeats"):
        if cfg[key] < 0:
            raise ConfigError(f"{key}: {cfg[key]} is negative (0 turns the confirmation off)")
    if cfg["stop_margin"] < 0:
        raise ConfigError(f"stop_margin: {cfg['stop_margin']} is negative (0: the criterion)")
    if not cfg["disc_sees_time"]:
        return
    run = None if tr is None or len(tr.step) == 0 else int(tr.step.max()) + 1
    if cfg["burn_in"] or cfg["reset_from_demos"] or run not in (None, cfg["episode_steps"]):
        raise ConfigError(
            f"disc_sees_time: the learner's episodes must be the demos' runs (episode_steps "
            f"{cfg['episode_steps']} against runs of {run}, reset_from_demos "
            f"{cfg['reset_from_demos']}, burn_in {cfg['burn_in']}; need equal, 0, 0)"
        )


def make_ppo(cfg: dict[str, Any], env: VecEnv) -> PPO:
    """SB3 PPO with a profile's settings, a categorical policy over the direction bins: an MLP
    on the position (``actor_net_arch``) or, with ``tilings`` > 0, on the tile coding of the
    position in its place (actor and critic each read the tiles; ``actor_net_arch: []`` is
    linear in them)."""
    kwargs: dict[str, Any] = {
        "net_arch": {"pi": list(cfg["actor_net_arch"]), "vf": list(cfg["net_arch"])}
    }
    if cfg["tilings"] > 0:
        kwargs["features_extractor_class"] = TileFeatures
        kwargs["features_extractor_kwargs"] = {
            "tilings": cfg["tilings"],
            "cells": cfg["tile_cells"],
        }
    check_config(cfg)
    natural = cfg["actor_step"] == "natural"
    if natural:  # SB3's eps for its default Adam
        kwargs.update(optimizer_class=TileNaturalStep, optimizer_kwargs={"eps": 1e-5})
    model = PPO(
        PositionActorPolicy if cfg["critic_sees_lambda"] else "MlpPolicy",
        env,
        learning_rate=learning_rate_schedule(cfg),
        n_steps=cfg["n_steps"],
        batch_size=cfg["batch_size"],
        n_epochs=cfg["n_epochs"],
        gamma=cfg["gamma"],
        gae_lambda=cfg["gae_lambda"],
        clip_range=cfg["clip_range"],
        ent_coef=cfg["ent_coef"],
        target_kl=cfg["target_kl"] if cfg["target_kl"] > 0 else None,
        policy_kwargs=kwargs,
        seed=cfg["seed"],
        device="cpu",
        verbose=0,
    )
    model.set_logger(quiet_logger())
    if natural:
        model.policy.optimizer.attach(model.policy.action_net.weight, cfg["batch_size"])
    return model


def tile_visits(model: PPO) -> np.ndarray:
    """The fraction of the last rollout's samples in which each of the actor's tiles is
    active (:meth:`TileNaturalStep.set_visits`)."""
    fx = model.policy.pi_features_extractor
    obs = model.rollout_buffer.observations.reshape(-1, model.observation_space.shape[0])
    idx = tile_indices(obs[:, :2], fx.tilings, fx.cells)
    return np.bincount(idx.ravel(), minlength=fx.features_dim) / len(obs)


#: behavioural cloning holds out every HOLDOUT-th demo run, to report a held-out NLL
HOLDOUT = 10


def actor_parameters(model: PPO) -> list[torch.nn.Parameter]:
    pol = model.policy
    return [*pol.mlp_extractor.policy_net.parameters(), *pol.action_net.parameters()]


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


def ppo_to_policy(model: PPO, task: TaskConfig, k: int, extra: dict[str, Any] | None = None):
    """The PPO actor (tanh MLP + logits) as a ``categorical_direction_mlp`` :class:`Policy`; its
    first layer keeps the position inputs only (lambda, if observed, is masked for the actor),
    or the position and its tiles (``position_tiles``)."""
    pol = model.policy
    arch: dict[str, Any] = {"type": "categorical_direction_mlp", "activation": "tanh"}
    arch["directions"] = k
    obs_dim = 2
    fx = pol.pi_features_extractor
    if isinstance(fx, TileFeatures):
        arch["position_tiles"] = {"tilings": fx.tilings, "cells": fx.cells}
        obs_dim = fx.features_dim
    return torch_mlp_policy(
        "distilled",
        task,
        arch,
        [m for m in pol.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)],
        {"logits": pol.action_net},
        extra,
        obs_dim=obs_dim,
    )


def init_actor_weights(
    cfg: dict[str, Any], task: TaskConfig
) -> tuple[dict[str, np.ndarray], str] | None:
    """``init_policy``: the actor weights (and their sha256) of the memoryless pi(s) file to start
    from in place of the BC warm start, or None. It must be for the same task and have this
    learner's actor: direction bins, tile coding and hidden layers. Anything else, or
    ``bc_epochs`` > 0 beside it, is one :class:`ConfigError`."""
    path = cfg["init_policy"]
    if not path:
        return None
    if cfg["bc_epochs"] > 0:
        raise ConfigError(
            f"init_policy {path}: it replaces the BC warm start; set bc_epochs 0, "
            f"not {cfg['bc_epochs']}"
        )
    try:
        pol = load_policy(path, task=task)
    except (OSError, PolicyFileError) as exc:
        raise ConfigError(f"init_policy: {exc}") from None
    arch = pol.metadata["architecture"]
    tiles = {"tilings": cfg["tilings"], "cells": cfg["tile_cells"]} if cfg["tilings"] > 0 else None
    want = ("categorical_direction_mlp", "tanh", cfg["directions"], tiles, cfg["actor_net_arch"])
    got = (
        arch.get("type"),
        arch.get("activation"),
        arch.get("directions"),
        arch.get("position_tiles"),
        arch.get("hidden"),
    )
    if pol.is_expert or pol.is_recurrent:
        raise ConfigError(f"init_policy {path}: the {pol.kind} policy is not a memoryless pi(s)")
    if got != want:
        raise ConfigError(
            f"init_policy {path}: its actor (type, activation, directions, tiles, hidden) is "
            f"{got}; this learner's actor is {want}"
        )
    return dict(pol.weights), pol.sha256


def set_actor_weights(model: PPO, weights: dict[str, np.ndarray]) -> None:
    """Copy a policy file's actor (``hidden.K``, ``logits``: :func:`ppo_to_policy`'s names) into
    the PPO actor. The first layer's columns past the file's inputs are zero (an actor that
    reads the position only, in a learner whose observation also has lambda)."""
    pol = model.policy
    hidden = [m for m in pol.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    layers = [*((f"hidden.{k}", lin) for k, lin in enumerate(hidden)), ("logits", pol.action_net)]
    with torch.no_grad():
        for i, (name, lin) in enumerate(layers):
            w = torch.as_tensor(weights[f"{name}.weight"], dtype=lin.weight.dtype)
            rows, cols = lin.weight.shape
            if w.shape[0] != rows or w.shape[1] > cols or (i > 0 and w.shape[1] != cols):
                raise ConfigError(
                    f"init_policy: {name}.weight is {tuple(w.shape)}, the learner's {(rows, cols)}"
                )
            lin.weight.zero_()
            lin.weight[:, : w.shape[1]] = w
            lin.bias.copy_(torch.as_tensor(weights[f"{name}.bias"], dtype=lin.bias.dtype))


# -- the adversarial loop ---------------------------------------------------------------------


def meets_with_margin(row: dict[str, Any], margin: float) -> bool:
    """An evaluation row meets the criterion with at least ``margin`` of selection margin (a
    fresh judgement of the same policy moves its margin by about 0.016: docs/experiments)."""
    return bool(row["meets_criterion"] and row["margin"] >= margin)


class GailCallback(BaseCallback):
    """Between PPO rollouts: train D on the recent rollouts' pairs vs the expert's, take the BC
    term's steps (if any); evaluate every ``eval_every`` env steps and the last weights
    (criterion of the distilled policy, JS to the demos); log; ``stop_on_criterion``: end
    training at the first evaluation that meets it, confirmed."""

    def __init__(self, cfg, task, demos, disc, log_path, t_start, progress, tb=None) -> None:
        super().__init__()
        self.cfg, self.task, self.demos, self.disc = cfg, task, demos, disc
        self.progress, self.t_start = progress, t_start
        self.lambda_scale = demos.lambda_scale if cfg["disc_sees_lambda"] else None
        self.expert = expert_inputs(demos, cfg)
        self.opt = torch.optim.Adam(disc.parameters(), lr=cfg["disc_learning_rate"])
        self.gen = torch.Generator().manual_seed(cfg["seed"])
        # the learner's pairs of the last disc_replay rollouts, D's learner side
        self.replay: deque[torch.Tensor] = deque(maxlen=max(1, cfg["disc_replay"]))
        self.anchor = None
        self.split_half_js = float("nan")  # the matched yardstick, from the first evaluation
        self.next_eval = cfg["eval_every"]
        self.reached_at: dict[str, Any] | None = None
        self.last_disc = {"disc_loss": float("nan"), "disc_accuracy": float("nan")}
        # every evaluated checkpoint (the start first): (row, the exported weights)
        self.checkpoints: list[tuple[dict[str, Any], dict[str, np.ndarray]]] = []
        # stop_on_criterion: the confirmations of evaluations that met it, and the one that held
        self.stop_checks: list[dict[str, Any]] = []
        self.stopped: dict[str, Any] | None = None
        self.average: dict[str, np.ndarray] | None = None  # the actor's averaged weights
        self.log = EvalLog(log_path, tb)
        self.history = self.log.history
        self.discount = discount_at(cfg)

    def _on_rollout_start(self) -> None:
        # SB3 discounts with both: the truncation bootstrap and the buffer's GAE
        self.model.gamma = self.model.rollout_buffer.gamma = self.discount(self.num_timesteps)
        # here, not at the rollout's end, the weights have trained on every step collected
        if self.num_timesteps >= self.next_eval:
            self.next_eval += self.cfg["eval_every"]
            self.evaluate_now()

    def _on_step(self) -> bool:
        if self.progress is not None:
            self.progress.update(self.training_env.num_envs)
        return self.stopped is None  # SB3 ends training before it trains on this rollout

    def _on_rollout_end(self) -> None:
        obs, act, lam, steps = self.training_env.take_samples()
        lam = lam if self.lambda_scale else None
        act = act if self.cfg["disc_sees_action"] else None
        steps = steps if self.cfg["disc_sees_time"] else None
        self.replay.append(
            disc_inputs(obs, act, lam, self.lambda_scale or 1.0, steps, self.demos.steps_per_run)
        )
        self.last_disc = train_discriminator(
            self.disc,
            self.opt,
            self.expert,
            torch.cat(list(self.replay)),
            self.cfg["disc_updates"],
            self.cfg["disc_batch_size"],
            self.cfg["grad_penalty"],
            self.gen,
        )
        if isinstance(self.model.policy.optimizer, TileNaturalStep):
            self.model.policy.optimizer.set_visits(tile_visits(self.model))
        stats = self.training_env.rollout_stats()
        for key, value in {**self.last_disc, **stats}.items():  # dumped by PPO after this rollout
            self.logger.record(f"gail/{key}", value)
        if self.anchor is not None:
            self.logger.record("gail/bc_anchor_nll", self.anchor_step())
        if 0 < self.cfg["average_from"] <= self.num_timesteps:
            self.update_average()

    def start_anchor(self, model: PPO) -> None:
        """BC steps between rollouts (``bc_anchor_updates`` > 0), on the demos BC fitted: the
        adversarial updates then move the actor only where D's reward says so consistently,
        instead of diffusing it (GAIL with a BC term)."""
        if self.cfg["bc_anchor_updates"] <= 0:
            return
        log_prob, target, held = bc_inputs(model, self.demos, self.cfg["directions"])
        rows = torch.as_tensor(np.flatnonzero(~held))
        opt = torch.optim.Adam(actor_parameters(model), lr=self.cfg["learning_rate"])
        self.anchor = (log_prob, target, rows, opt)

    def anchor_step(self) -> float:
        log_prob, target, rows, opt = self.anchor
        losses = []
        for _ in range(self.cfg["bc_anchor_updates"]):
            idx = rows[torch.randint(len(rows), (self.cfg["bc_batch_size"],), generator=self.gen)]
            loss = -log_prob(idx, target[idx]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        return float(np.mean(losses))

    def update_average(self) -> None:
        """One step of the exponential moving average of the actor's weights (``average_decay``
        per rollout), from ``average_from`` learner steps on."""
        w = ppo_to_policy(self.model, self.task, self.cfg["directions"]).weights
        if self.average is None:
            self.average = {k: v.copy() for k, v in w.items()}
            return
        beta = self.cfg["average_decay"]
        for k, v in w.items():
            self.average[k] = beta * self.average[k] + (1.0 - beta) * v

    def policy(self, model: PPO) -> Policy:
        """What is evaluated and exported: the learner, or the average of its weights once
        there is one."""
        policy = ppo_to_policy(model, self.task, self.cfg["directions"])
        return policy if self.average is None else Policy(policy.metadata, dict(self.average))

    def evaluate_now(self, model: PPO | None = None, env_steps: int | None = None):
        """Evaluate the current learner (or ``model`` before training); keep its weights."""
        model = model or self.model
        policy = self.policy(model)
        c = self.cfg
        row = evaluation_row(
            policy,
            self.task,
            self.demos,
            c["eval_runs"],
            c["eval_steps"],
            c["js_runs"],
            10_000 + len(self.history),
        )
        self.split_half_js = row["demo_split_half_js"]
        row = {
            "env_steps": self.num_timesteps if env_steps is None else env_steps,
            "wall_s": round(time.monotonic() - self.t_start, 2),
            **{k: round(v, 4) for k, v in self.last_disc.items()},
            **row,
            **{
                k: round(v, 4)
                for k, v in direction_alignment(self.disc, policy, self.demos, c).items()
            },
        }
        self.log.append(row)
        if self.progress is not None:
            fr = " ".join(
                f"{n} {row[f'{n}_mean']:.3f}/{row[f'{n}_worst']:.3f}"
                for n in self.task.region_names
            )
            self.progress.set_postfix_str(f"{fr} JS {row['js_to_demos']:.4f}")
        if row["meets_criterion"] and self.reached_at is None:
            self.reached_at = {"env_steps": row["env_steps"], "wall_s": row["wall_s"]}
        self.checkpoints.append((row, policy.weights))
        if c["stop_on_criterion"] and meets_with_margin(row, c["stop_margin"]):
            self.check_stop(policy)
        return row

    def check_stop(self, policy: Policy) -> None:
        """``stop_on_criterion``: the evaluation just made met the criterion with a margin of
        ``stop_margin``; stop there when its confirmation (:func:`confirm`, fresh seeds) does
        too, else go on training."""
        i = len(self.checkpoints) - 1
        row = self.checkpoints[i][0]
        check = {"checkpoint": i, "env_steps": row["env_steps"], "evaluated_margin": row["margin"]}
        if self.cfg["confirm_repeats"] > 0:
            check |= confirm(self.cfg, self.task, self.demos, policy)
        else:
            check |= row
        self.stop_checks.append(check)
        if meets_with_margin(check, self.cfg["stop_margin"]):
            self.stopped = check

    def _on_training_end(self) -> None:
        if self.stopped is None and self.checkpoints[-1][0]["env_steps"] != self.num_timesteps:
            self.evaluate_now()  # the last weights too, as the recurrent trainer's last epoch
        self.log.close()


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


def train_gail(
    cfg: dict[str, Any],
    task: TaskConfig,
    tr: Transitions,
    log_path: Path | None = None,
    progress: bool = True,
    tensorboard: str | Path | None = None,
    return_start: bool = False,
):
    """Distil the demonstrations ``tr`` with GAIL; return the policy and a training report
    (``return_start``: and the policy GAIL started from, BC alone when there is a warm start).
    ``tensorboard``: a folder for SB3's TensorBoard logger (PPO's scalars, ``gail/disc_loss``
    and ``gail/disc_accuracy`` per rollout, and every evaluation row as ``eval/<column>``)."""
    check_config(cfg, tr)
    init = init_actor_weights(cfg, task)
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    t_start = time.monotonic()
    k = cfg["directions"]
    demos = Demos(tr, task, cfg["burn_in"])
    env = DirectionVecEnv(
        cfg["num_envs"],
        task,
        k,
        cfg["episode_steps"],
        demos,
        cfg["reset_from_demos"],
        cfg["seed"],
        observe_lambda=cfg["critic_sees_lambda"],
    )
    env.seed(cfg["seed"])
    model = make_ppo(cfg, env)
    tb = tensorboard_logger(tensorboard)
    if tb is not None:
        model.set_logger(tb)
    disc = Discriminator(
        expert_inputs(demos, cfg).numpy(),
        list(cfg["disc_net_arch"]),
        cfg["normalize_inputs"],
        {"tilings": cfg["disc_tilings"], "cells": cfg["disc_tile_cells"]}
        if cfg["disc_tilings"] > 0
        else None,
    )
    env.reward_fn = make_reward_fn(
        disc,
        cfg["reward_form"],
        demos.lambda_scale if cfg["disc_sees_lambda"] else None,
        cfg["disc_sees_action"],
        demos.steps_per_run if cfg["disc_sees_time"] else None,
    )
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=cfg["total_steps"], unit="step", unit_scale=True, desc="gail", mininterval=1.0
        )
    cb = GailCallback(cfg, task, demos, disc, log_path, t_start, bar, tb)
    report: dict[str, Any] = {"demo_transitions": len(demos), "demo_runs": demos.runs}
    if init is not None:  # a policy file's actor in place of the BC warm start
        set_actor_weights(model, init[0])
        report["init_policy"] = {"path": str(cfg["init_policy"]), "sha256": init[1]}
    elif cfg["bc_epochs"] > 0:
        t_bc = time.monotonic()
        report["bc"] = bc_warm_start(
            model,
            demos,
            k,
            cfg["bc_epochs"],
            cfg["bc_batch_size"],
            cfg["bc_learning_rate"],
            cfg["seed"],
            task,
        )
        report["bc"]["wall_s"] = round(time.monotonic() - t_bc, 2)
    report["start"] = cb.evaluate_now(model, env_steps=0)  # after the warm start, if any
    cb.start_anchor(model)
    start = ppo_to_policy(model, task, k) if return_start else None
    model.learn(cfg["total_steps"], callback=cb)
    if bar is not None:
        bar.close()
    last = cb.policy(model)  # the average, if there is one
    chosen, selected, confirmation = last.weights, None, []
    env_steps = int(model.num_timesteps)
    if cb.stopped is not None:  # the checkpoint that met the criterion, confirmed
        selected, confirmation = cb.stopped, cb.stop_checks
        chosen = cb.checkpoints[selected["checkpoint"]][1]
        env_steps = selected["env_steps"]  # SB3 stepped the learners once more, not trained
    elif cfg["keep_best"] and cb.checkpoints:
        i, confirmation = select_checkpoint(cfg, task, demos, cb.checkpoints, last.metadata)
        selected = next((r for r in confirmation if r["checkpoint"] == i), cb.checkpoints[i][0])
        chosen = cb.checkpoints[i][1]
    policy = ppo_to_policy(
        model,
        task,
        k,
        {
            "training": {
                "algorithm": "GAIL (SB3 PPO learner, torch discriminator)",
                "config": cfg,
                "env_steps": env_steps,
                "demo_transitions": len(demos),
                "demo_sha256": tr.custom_data.get("acrl.policy_sha256", ""),
                "selected": selected,
                "bc": report.get("bc"),
                "init_policy": report.get("init_policy"),
            }
        },
    )
    policy = Policy(policy.metadata, chosen)
    report.update(
        {
            "env_steps": env_steps,
            "wall_s": round(time.monotonic() - t_start, 2),
            "demo_split_half_js": cb.split_half_js,
            "reached_criterion_at": cb.reached_at,
            "stopped_at": None if cb.stopped is None else cb.stopped["env_steps"],
            "stop_checks": cb.stop_checks,
            "selected": selected,
            "confirmation": confirmation,
            "history": cb.history,
        }
    )
    return (policy, report, start) if return_start else (policy, report)
