"""SB3 vector environments over a task's :class:`~acrl_sim.tasks.api.BatchSim`. No ROS.

One class, three rewards (``mode``), all batched in numpy:

* ``augmented`` (the A-CRL expert, Algorithm 1): observation ``(features(s), lambda /
  lambda_scale)``, lambda drawn in ``[0, lambda_max]^m`` per episode and held, reward the
  Lagrangian ``r_0 + sum_i lambda_i (r_i - c_i)``; with ``normalize_reward`` divided by
  ``reward_floor + sum(lambda)``, a positive constant per episode, so each lambda's maximiser is
  unchanged while the reward's scale no longer grows with lambda;
* ``objective`` (unconstrained SAC): observation ``features(s)``, reward ``r_0``;
* ``plain``: observation ``features(s)``, reward ``r_0``, for :class:`PrimalDualVecEnv`.

Episodes are truncated after the task's ``episode_steps``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnvWrapper

from acrl_sim.envs import BatchedVecEnv
from acrl_sim.tasks.api import Task
from dual_updater.dual import DualDynamics

MODES = ("augmented", "objective", "plain")


def observation(task: Task, features: np.ndarray, lambdas: np.ndarray | None) -> np.ndarray:
    """The network input: features, then lambda / lambda_scale for an expert."""
    if lambdas is None:
        return np.asarray(features, dtype=np.float32)
    lam = np.asarray(lambdas) / task.spec.lambda_scale
    return np.concatenate([features, lam], axis=-1).astype(np.float32)


def lagrangian(task: Task, r0: np.ndarray, r: np.ndarray, lambdas: np.ndarray) -> np.ndarray:
    """``r_0 + sum_i lambda_i (r_i - c_i)`` (eq. 2.6), batched."""
    return r0 + (np.asarray(lambdas) * (r - task.requirements)).sum(axis=-1)


class TaskVecEnv(BatchedVecEnv):
    """``num_envs`` copies of a task stepped together as an SB3 ``VecEnv``."""

    def __init__(
        self,
        task: Task,
        num_envs: int,
        mode: str = "augmented",
        seed: int = 0,
        normalize_reward: bool = True,
    ) -> None:
        if mode not in MODES:
            raise ValueError(f"mode {mode!r}: one of {', '.join(MODES)}")
        self.task, self.mode, self.normalize_reward = task, mode, normalize_reward
        self.episode_steps = task.spec.episode_steps
        self.render_mode = None
        k, m = len(task.feature_names), task.num_constraints
        dim = k + (m if mode == "augmented" else 0)
        obs_space = spaces.Box(-np.inf, np.inf, (dim,), dtype=np.float32)
        super().__init__(num_envs, obs_space, task.action_space)
        self.rng = np.random.default_rng(seed)
        self.sim = task.make_sim(num_envs, seed)
        self.lambdas = np.zeros((num_envs, m))
        self.t = np.zeros(num_envs, dtype=np.int64)
        self._actions = np.zeros((num_envs, task.action_dim))

    def _reset_agents(self, idx: np.ndarray) -> None:
        self.sim.reset(idx)
        if self.mode == "augmented":
            m = self.task.num_constraints
            self.lambdas[idx] = self.rng.uniform(0.0, self.task.spec.lambda_max, (len(idx), m))
        self.t[idx] = 0

    def _obs(self) -> np.ndarray:
        lam = self.lambdas if self.mode == "augmented" else None
        return observation(self.task, self.sim.features(), lam)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)

    def step_wait(self):
        _, r0, r = self.sim.step(self._actions)
        self.t += 1
        if self.mode == "augmented":
            rewards = lagrangian(self.task, r0, r, self.lambdas)
            if self.normalize_reward:
                rewards = rewards / (self.task.spec.reward_floor + self.lambdas.sum(axis=-1))
        else:
            rewards = r0
        dones = self.t >= self.episode_steps
        infos: list[dict[str, Any]] = [
            {"constraint_rewards": r[i], "objective_reward": r0[i]} for i in range(self.num_envs)
        ]
        return self._end_episodes(dones, infos), rewards.astype(np.float32), dones, infos


class PrimalDualVecEnv(VecEnvWrapper):
    """The primal-dual baseline's env: the agent sees s alone; one lambda shared by all agents
    follows Algorithm 2 on the batch-mean constraint rewards, and the reward is the Lagrangian
    with the lambda in force (normalised as the expert's). ``trace`` logs the multiplier."""

    def __init__(self, venv: TaskVecEnv, normalize_reward: bool = True) -> None:
        super().__init__(venv)
        task = venv.task
        self.task, self.normalize_reward = task, normalize_reward
        self.dual = DualDynamics(task.dual_requirements, task.spec.eta, task.spec.epoch)
        self.trace: list[np.ndarray] = []

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def step_wait(self):
        obs, _, dones, infos = self.venv.step_wait()
        r = np.stack([info["constraint_rewards"] for info in infos])
        r0 = np.array([info["objective_reward"] for info in infos])
        lam = self.dual.lambdas.copy()
        rewards = lagrangian(self.task, r0, r, lam)
        if self.normalize_reward:
            rewards = rewards / (self.task.spec.reward_floor + lam.sum())
        self.dual.step(r.mean(axis=0))
        self.trace.append(lam)
        return obs, rewards.astype(np.float32), dones, infos
