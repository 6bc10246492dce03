"""Dual dynamics of A-CRL execution (thesis Algorithm 2, eq. 2.8), batched. No ROS imports.

``lambda_0 = 0``; the steps are split into epochs of ``T_0`` steps, and at the end of epoch ``k``

    lambda_{k+1} = [ lambda_k - eta / T_0 * sum_{t in epoch k} (r_t - c) ]_+

Step ``t`` is taken with the multiplier *in force* at that step, ``lambda_{floor(t / T_0)}``.
"""

from __future__ import annotations

import numpy as np


class DualDynamics:
    """The multipliers of ``batch`` independent runs with ``m`` constraints each.

    Call :meth:`step` once per environment step with the constraint rewards ``r_t`` of that
    step; :attr:`lambdas` is always the multiplier in force for the *next* step.
    """

    def __init__(
        self,
        requirements: np.ndarray | list[float],
        eta: float = 0.1,
        epoch: int = 1,
        batch: int | None = None,
    ) -> None:
        self.requirements = np.asarray(requirements, dtype=np.float64).reshape(-1)
        if self.requirements.size < 1:
            raise ValueError("need at least one constraint")
        if not eta > 0 or int(epoch) != epoch or epoch < 1:
            raise ValueError(f"need eta > 0 and an integer epoch >= 1, got {eta}, {epoch}")
        self.eta = float(eta)
        self.epoch = int(epoch)
        self.batch = batch
        shape = (self.num_constraints,) if batch is None else (batch, self.num_constraints)
        self.lambdas = np.zeros(shape)
        self._accumulated = np.zeros(shape)
        self.steps = 0
        self._run_steps = np.zeros(shape[:-1], dtype=np.int64)  # steps since each run's reset

    @property
    def num_constraints(self) -> int:
        return int(self.requirements.size)

    def reset(self) -> None:
        """Back to ``lambda_0 = 0`` at step 0."""
        self.lambdas[...] = 0.0
        self._accumulated[...] = 0.0
        self.steps = 0
        self._run_steps[...] = 0

    def reset_runs(self, idx: np.ndarray, lambdas: np.ndarray | None = None) -> None:
        """Restart runs ``idx`` of a batch at the start of an epoch, with ``lambda_0 = 0`` or
        the given multipliers (as if continuing an expert's run at an epoch boundary)."""
        self.lambdas[idx] = 0.0 if lambdas is None else lambdas
        self._accumulated[idx] = 0.0
        self._run_steps[idx] = 0

    def step(self, constraint_rewards: np.ndarray) -> np.ndarray:
        """Account the rewards of one step; returns the multiplier in force for the next step."""
        r = np.asarray(constraint_rewards, dtype=np.float64)
        if r.shape != self.lambdas.shape:
            raise ValueError(f"expected rewards of shape {self.lambdas.shape}, got {r.shape}")
        self._accumulated += r - self.requirements
        self.steps += 1
        self._run_steps += 1
        end = (self._run_steps % self.epoch == 0)[..., None]  # runs at the end of an epoch
        self.lambdas = np.where(
            end,
            np.maximum(self.lambdas - (self.eta / self.epoch) * self._accumulated, 0.0),
            self.lambdas,
        )
        self._accumulated = np.where(end, 0.0, self._accumulated)
        return self.lambdas


def dual_trajectory(
    constraint_rewards: np.ndarray,
    requirements: np.ndarray | list[float],
    eta: float = 0.1,
    epoch: int = 1,
) -> np.ndarray:
    """Offline recomputation: the multiplier in force at each step of a recorded run.

    ``constraint_rewards`` has shape ``(T, m)`` (or ``(T, N, m)`` for N runs); the result has the
    same shape, row ``t`` being ``lambda_{floor(t / T_0)}`` (row 0 is all zeros).
    """
    r = np.asarray(constraint_rewards, dtype=np.float64)
    batch = None if r.ndim == 2 else r.shape[1]
    dual = DualDynamics(requirements, eta, epoch, batch)
    out = np.empty_like(r)
    for t in range(r.shape[0]):
        out[t] = dual.lambdas
        dual.step(r[t])
    return out


class RunDual:
    """Algorithm 2 on the graph: rewards keyed by (run, step) in, multipliers keyed by step out.

    :meth:`on_rewards` applies the rewards of a run's steps exactly once and in order, and
    returns an event with the multipliers to publish, each ``(step, lambda_step)``:

    * ``run_start``: rewards of step 0 (of a new run): ``lambda_0`` and ``lambda_1``;
    * ``applied``: the next step's rewards: ``lambda_{step+1}``;
    * ``repeated``: rewards of a step already applied (a re-send): ``lambda_step`` and
      ``lambda_{step+1}`` again, unchanged, for a reader that lost one;
    * ``ahead``: rewards of a later step than the next (one was lost; the sim re-sends it):
      nothing, the step is not applied;
    * ``other_run``: a step > 0 of a run that is not the current one: nothing;
    * ``no_history``: the first rewards seen are of a step > 0 of a run this updater has no
      state of (see :meth:`restore`): lambda cannot be recomputed.

    :meth:`state` and :meth:`restore` carry the whole state across a restart, so a restored
    updater goes on exactly where the saved one stopped (lambda, the epoch's accumulated
    rewards and its position in the epoch).
    """

    KEEP = 8  #: multipliers kept for re-sends

    def __init__(self, requirements, eta: float = 0.1, epoch: int = 1) -> None:
        self.dual = DualDynamics(requirements, eta, epoch)
        self.run: int | None = None
        self.next_step = 0  #: the step whose rewards are applied next
        self.history: dict[int, np.ndarray] = {}

    def _keep(self, step: int) -> tuple[int, np.ndarray]:
        lam = self.dual.lambdas.copy()
        self.history[step] = lam
        self.history.pop(step - self.KEEP, None)
        return step, lam

    def state(self) -> tuple[int, int, np.ndarray, np.ndarray]:
        """``(run, next_step, lambda in force at next_step, rewards accumulated in its epoch)``."""
        return self.run, self.next_step, self.dual.lambdas.copy(), self.dual._accumulated.copy()

    def restore(self, run: int, next_step: int, lambdas, accumulated) -> None:
        self.run, self.next_step = run, int(next_step)
        d = self.dual
        d.lambdas = np.asarray(lambdas, dtype=np.float64).copy()
        d._accumulated = np.asarray(accumulated, dtype=np.float64).copy()
        d.steps = self.next_step
        d._run_steps = np.array(self.next_step, dtype=np.int64)  # its position in the epoch
        self.history = {self.next_step: d.lambdas.copy()}

    def on_rewards(self, run: int, step: int, rewards) -> tuple[str, list]:
        if step == 0 and run != self.run:
            self.run, self.next_step = run, 0
            self.dual.reset()
            self.history.clear()
            out = [self._keep(0)]
            self.dual.step(np.asarray(rewards, dtype=np.float64))
            self.next_step = 1
            return "run_start", [*out, self._keep(1)]
        if self.run is None:
            return "no_history", []
        if run != self.run:
            return "other_run", []
        if step < self.next_step:
            return "repeated", [(s, self.history[s]) for s in (step, step + 1) if s in self.history]
        if step > self.next_step:
            return "ahead", []
        self.dual.step(np.asarray(rewards, dtype=np.float64))
        self.next_step += 1
        return "applied", [self._keep(step + 1)]
