"""Replay from bags for the A-CRL expert: every recorded transition is valid for every lambda.

The constraint rewards r_i(s') depend on the state alone, so a transition (s, a, s') recorded
under any lambda can be relabelled with a freshly drawn lambda: observation (s, lambda), the
same action, reward ``r_lambda(s')`` recomputed from the recorded rewards of the next step.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer

from acrl_sim.bag import Transitions
from acrl_sim.envs import augmented_reward, make_observation
from acrl_sim.world import TaskConfig, World


def relabel(
    tr: Transitions, task: TaskConfig, rng: np.random.Generator, normalize_reward: bool
) -> dict[str, np.ndarray]:
    """Transitions with s' (``done`` rows dropped) under lambda ~ U[0, lambda_max]^m."""
    keep = np.flatnonzero(~tr.done)
    lam = rng.uniform(0.0, task.augmentation.lambda_max, (len(keep), task.num_regions))
    r_next = tr.rewards[keep + 1]  # r(s') is recorded with the next step's pose
    return {
        "obs": make_observation(task, tr.states[keep], lam),
        "next_obs": make_observation(task, tr.next_states[keep], lam),
        "actions": tr.actions[keep].astype(np.float32),
        "rewards": augmented_reward(World(task), r_next, lam, normalize_reward).astype(np.float32),
        "lambdas": lam,
        "constraint_rewards_next": r_next,
    }


def fill_replay_buffer(buffer: ReplayBuffer, data: dict[str, np.ndarray]) -> int:
    """Put relabelled transitions into an SB3 replay buffer (as non-terminal steps)."""
    n_envs = buffer.n_envs
    n = min(len(data["obs"]) // n_envs * n_envs, buffer.buffer_size * n_envs)
    rows = n // n_envs
    if rows == 0:
        return 0
    start = buffer.pos
    end = min(start + rows, buffer.buffer_size)
    rows = end - start
    sl = slice(start, end)
    k = rows * n_envs
    buffer.observations[sl] = data["obs"][:k].reshape(rows, n_envs, -1)
    buffer.next_observations[sl] = data["next_obs"][:k].reshape(rows, n_envs, -1)
    buffer.actions[sl] = data["actions"][:k].reshape(rows, n_envs, -1)
    buffer.rewards[sl] = data["rewards"][:k].reshape(rows, n_envs)
    buffer.dones[sl] = 0.0
    buffer.timeouts[sl] = 0.0
    buffer.pos = end % buffer.buffer_size
    buffer.full = buffer.full or end == buffer.buffer_size
    return k
