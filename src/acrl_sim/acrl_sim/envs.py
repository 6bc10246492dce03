"""gymnasium and stable-baselines3 environments over :class:`acrl_sim.world.World`.

* :class:`AugmentedRegionsEnv` (A-CRL training, Algorithm 1): observation
  ``(x/size, y/size, lambda_1/lambda_scale, ..., lambda_m/lambda_scale)``; lambda is drawn
  uniformly in ``[0, lambda_max]^m`` at every reset and held for the episode; the reward of a
  step is ``r_lambda(s') = r_0 + sum_i lambda_i (r_i(s') - c_i)`` for the state it lands in;
  episodes are truncated after ``episode_steps`` (40) steps.
* :class:`PlainRegionsEnv` (imitation): observation ``(x/size, y/size)``; reward ``r_0``;
  ``info["constraint_rewards"]`` carries ``r_i(s')``.
* :class:`RegionsVecEnv`: N agents of either kind stepped by one numpy operation, as an SB3
  ``VecEnv`` (auto-reset, ``terminal_observation`` in the infos), so training is not bound by
  per-environment Python overhead. ``normalize_reward=True`` divides each episode's reward by
  ``sum(lambda) + 0.1``: a positive constant per episode (lambda is held), so the maximiser of
  the Lagrangian for each lambda is unchanged, but SAC's entropy bonus no longer swamps the
  reward at small lambda, where the dual dynamics spend most of their time.

Actions are boxes ``[-1, 1]^2``; the world moves along their direction at unit length.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from acrl_sim.world import TaskConfig, World


def observation_space(task: TaskConfig, augmented: bool) -> spaces.Box:
    m = task.num_regions if augmented else 0
    high = np.concatenate(
        [np.ones(2), np.full(m, task.augmentation.lambda_max / task.augmentation.lambda_scale)]
    ).astype(np.float32)
    return spaces.Box(low=np.zeros_like(high), high=high, dtype=np.float32)


#: With ``normalize_reward`` the reward of an episode is divided by ``sum(lambda) + LAMBDA_FLOOR``.
LAMBDA_FLOOR = 0.1

ACTION_SPACE = spaces.Box(low=-1.0, high=1.0, shape=(2,), dtype=np.float32)


def make_observation(
    task: TaskConfig, states: np.ndarray, lambdas: np.ndarray | None
) -> np.ndarray:
    """The policy input for positions (and lambda): the same scaling as the policy file's."""
    obs = np.asarray(states) / task.size
    if lambdas is not None:
        obs = np.concatenate([obs, np.asarray(lambdas) / task.augmentation.lambda_scale], axis=-1)
    return obs.astype(np.float32)


def augmented_reward(
    world: World, next_constraint_rewards: np.ndarray, lambdas: np.ndarray, normalize: bool
) -> np.ndarray:
    """The training reward of a transition that lands where ``r_i(s') = next_constraint_rewards``:
    ``r_lambda`` (eq. 2.6), divided by ``sum(lambda) + LAMBDA_FLOOR`` when ``normalize``."""
    rewards = world.lagrangian_rewards(next_constraint_rewards, lambdas)
    if normalize:
        rewards = rewards / (np.asarray(lambdas).sum(axis=-1) + LAMBDA_FLOOR)
    return rewards


class _RegionsEnv(gym.Env):
    metadata = {"render_modes": []}
    augmented = False

    def __init__(self, task: TaskConfig | None = None, episode_steps: int | None = None) -> None:
        self.task = task or TaskConfig()
        self.world = World(self.task)
        self.episode_steps = episode_steps or self.task.augmentation.episode_steps
        self.observation_space = observation_space(self.task, self.augmented)
        self.action_space = ACTION_SPACE
        self.state = np.zeros(2)
        self.lambdas = np.zeros(self.task.num_regions)
        self.t = 0

    def _obs(self) -> np.ndarray:
        return make_observation(self.task, self.state, self.lambdas if self.augmented else None)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.state = self.world.random_states(self.np_random, 1)[0]
        if self.augmented:
            self.lambdas = self.np_random.uniform(
                0.0, self.task.augmentation.lambda_max, self.task.num_regions
            )
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.state = self.world.step(self.state, action)
        r = self.world.constraint_rewards(self.state)
        self.t += 1
        if self.augmented:
            reward = float(self.world.lagrangian_rewards(r, self.lambdas))
        else:
            reward = float(self.task.objective_reward)
        truncated = self.t >= self.episode_steps
        return self._obs(), reward, False, truncated, {"constraint_rewards": r}


class AugmentedRegionsEnv(_RegionsEnv):
    """A-CRL training environment: state augmented with lambda, reward r_lambda."""

    augmented = True


class PlainRegionsEnv(_RegionsEnv):
    """The task on the plain state s (for imitation); reward r_0."""

    augmented = False


class BatchedVecEnv(VecEnv):
    """An SB3 ``VecEnv`` whose N environments are one object stepped by numpy: attributes and
    methods are the object's own, shared by all N. Subclasses keep ``rng`` and implement
    ``_reset_agents(idx)`` and ``_obs()``."""

    rng: np.random.Generator

    def _reset_agents(self, idx: np.ndarray) -> None:
        raise NotImplementedError

    def _obs(self) -> np.ndarray:
        raise NotImplementedError

    def reset(self) -> np.ndarray:
        if self._seeds[0] is not None:
            self.rng = np.random.default_rng(self._seeds[0])
        self._reset_seeds()
        self._reset_agents(np.arange(self.num_envs))
        return self._obs()

    def _end_episodes(self, dones: np.ndarray, infos: list[dict[str, Any]]) -> np.ndarray:
        """SB3's auto-reset: agents whose episode ended (truncation) get their last observation
        in ``infos`` and start again; returns the observations to hand back."""
        obs = self._obs()
        done_idx = np.flatnonzero(dones)
        if len(done_idx):
            for i in done_idx:
                infos[i]["terminal_observation"] = obs[i]
                infos[i]["TimeLimit.truncated"] = True
            self._reset_agents(done_idx)
            obs = self._obs()
        return obs

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        return [getattr(self, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
        return [getattr(self, method_name)(*args, **kwargs)] * len(self._get_indices(indices))

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False] * len(self._get_indices(indices))


class RegionsVecEnv(BatchedVecEnv):
    """``num_envs`` agents stepped together (one numpy operation per step), SB3-compatible."""

    def __init__(
        self,
        num_envs: int,
        task: TaskConfig | None = None,
        augmented: bool = True,
        episode_steps: int | None = None,
        seed: int = 0,
        normalize_reward: bool = False,
    ) -> None:
        self.task = task or TaskConfig()
        self.normalize_reward = normalize_reward
        self.world = World(self.task)
        self.augmented = augmented
        self.episode_steps = episode_steps or self.task.augmentation.episode_steps
        self.render_mode = None
        super().__init__(num_envs, observation_space(self.task, augmented), ACTION_SPACE)
        self.rng = np.random.default_rng(seed)
        m = self.task.num_regions
        self.states = np.zeros((num_envs, 2))
        self.lambdas = np.zeros((num_envs, m))
        self.t = np.zeros(num_envs, dtype=np.int64)
        self._actions = np.zeros((num_envs, 2))

    def _reset_agents(self, idx: np.ndarray) -> None:
        self.states[idx] = self.world.random_states(self.rng, len(idx))
        if self.augmented:
            self.lambdas[idx] = self.rng.uniform(
                0.0, self.task.augmentation.lambda_max, (len(idx), self.task.num_regions)
            )
        self.t[idx] = 0

    def _obs(self) -> np.ndarray:
        return make_observation(self.task, self.states, self.lambdas if self.augmented else None)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, 2)

    def step_wait(self):
        self.states = self.world.step(self.states, self._actions)
        r = self.world.constraint_rewards(self.states)
        self.t += 1
        if self.augmented:
            rewards = augmented_reward(self.world, r, self.lambdas, self.normalize_reward)
        else:
            rewards = np.full(self.num_envs, self.task.objective_reward)
        dones = self.t >= self.episode_steps
        infos: list[dict[str, Any]] = [{"constraint_rewards": r[i]} for i in range(self.num_envs)]
        return self._end_episodes(dones, infos), rewards.astype(np.float32), dones, infos
