"""The GAIL learner (thesis Algorithm 3's policy side): its environment, its policies, the
natural actor step, the PPO that trains them, and the actor's weights in and out of the policy
file. No ROS.

**The environment** (:class:`DirectionVecEnv`): the plain task for N learners, batched, whose
action is a direction bin; each learner's lambda follows Algorithm 2 on its own run, for the
discriminator and (``critic_sees_lambda``) the critic.

**The policy** is a categorical distribution over K direction bins, the angle uniform within
the chosen bin (``categorical_direction_mlp`` in the policy file): an MLP on the position or,
with ``tilings`` > 0, linear in a tile coding of it (``position_tiles``). Why this class and
these features: :mod:`gail_trainer.distill.gail`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3 import PPO
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor, FlattenExtractor
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from acrl_policy.features import position_tiles, tile_count, tile_indices
from acrl_policy.policy_file import PolicyFileError, load_policy
from acrl_sim.envs import BatchedVecEnv, make_observation, observation_space
from acrl_sim.world import ConfigError, TaskConfig, World
from dual_updater.dual import DualDynamics
from gail_trainer.distill.demos import Demos, bin_directions
from gail_trainer.distill.schedules import check_config, learning_rate_schedule
from gail_trainer.expert.train_expert import quiet_logger, torch_mlp_policy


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


def actor_parameters(model: PPO) -> list[torch.nn.Parameter]:
    pol = model.policy
    return [*pol.mlp_extractor.policy_net.parameters(), *pol.action_net.parameters()]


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
