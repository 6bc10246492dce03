"""The memoryless bound: the tabular occupancy imitator pi(a|s) = rho_E(s, a) / rho_E(s). No ROS.

GAIL's optimum is a memoryless policy whose state-action occupancy equals the expert's. This
builds that policy directly as a table: the expert's direction-bin frequencies in each cell of a
``grid x grid`` partition of the square, the angle uniform within the bin (as the learners'
categorical head). No function approximator and no adversarial training can beat its per-run
figures by matching occupancy alone, so its worst run is the memoryless bound the reports
show beside pi(s) (``bench/occupancy_bound.py`` measures it against the expert).
"""

from __future__ import annotations

import numpy as np

from acrl_sim.world import TaskConfig
from gail_trainer.distill.demos import bin_directions, direction_bins


class TabularPolicy:
    """pi(bin | cell) from counts, the angle uniform within the bin (like the GAIL learner)."""

    is_expert = False
    is_recurrent = False
    kind = "tabular"
    path = "<tabular occupancy imitator>"

    def __init__(self, probs: np.ndarray, grid: int, size: float) -> None:
        self.probs, self.grid, self.size = probs, grid, size
        self.cdf = probs.cumsum(axis=1)

    def _cells(self, states: np.ndarray) -> np.ndarray:
        cells = np.clip((np.asarray(states) / self.size * self.grid).astype(int), 0, self.grid - 1)
        return cells[:, 0] * self.grid + cells[:, 1]

    def act(self, states, lambdas, rng, deterministic=False):
        cdf = self.cdf[self._cells(states)]
        k = np.minimum((rng.random((len(states), 1)) > cdf).sum(axis=1), cdf.shape[1] - 1)
        return bin_directions(k, rng.random(len(k)), cdf.shape[1])

    def observe(self, states: np.ndarray) -> np.ndarray:
        """The table's input is the position itself (as a policy file's ``observe``)."""
        return np.asarray(states)

    def direction_probabilities(self, states: np.ndarray) -> np.ndarray:
        """``(N, K)`` bin probabilities at positions ``(N, 2)``."""
        return self.probs[self._cells(states)]

    def nll(self, states: np.ndarray, actions: np.ndarray) -> float:
        """The mean negative log-likelihood of the direction bins of unit ``actions``."""
        return float(direction_nll(self, states, actions).mean())


def direction_nll(policy, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """Each step's negative log-likelihood (nats) of the direction bin of unit ``actions (N, 2)``
    at positions ``states (N, 2)``, under a memoryless categorical policy: a
    ``categorical_direction_mlp`` policy file or the table (uniform: log K)."""
    probs = policy.direction_probabilities(policy.observe(states))
    k = direction_bins(actions, probs.shape[1])
    return -np.log(np.maximum(probs[np.arange(len(k)), k], 1e-300))


def tabular_imitator(
    states: np.ndarray, actions: np.ndarray, task: TaskConfig, grid: int = 50, bins: int = 16
) -> TabularPolicy:
    """The table counted from expert ``states (N, 2)`` and unit ``actions (N, 2)``; cells the
    expert never visits act uniformly."""
    cells = np.clip((np.asarray(states) / task.size * grid).astype(int), 0, grid - 1)
    counts = np.zeros((grid * grid, bins))
    np.add.at(counts, (cells[:, 0] * grid + cells[:, 1], direction_bins(actions, bins)), 1.0)
    counts += 1e-3
    return TabularPolicy(counts / counts.sum(axis=1, keepdims=True), grid, task.size)
