"""A recurrent policy's memory on the graph, keyed by the step each pose carries. No ROS.

A recurrent policy's action at step t depends on every pose s_0 .. s_t of its run, so it must
consume each of them exactly once and in order. The memory therefore advances only on the pose
of the step it expects next; it restarts on a pose stamped step 0; and anything else is
refused, never absorbed:

* ``gap``: a pose of a later step than the next one (poses were lost): the memory cannot be
  rebuilt from what arrived, so it is invalid until the next run starts (step 0);
* ``stale``: a pose of an earlier step than the next one (a replayed history, a duplicate);
* ``no_history``: a pose while the memory is invalid (after a gap, or the node joined a run
  already under way).

Only ``run_start`` and ``acted`` give an action.
"""

from __future__ import annotations

import numpy as np

from acrl_policy.policy_file import Policy


class StepMemory:
    """Serves ``policy`` one run at a time: :meth:`on_pose` gives ``(event, action | None)``."""

    def __init__(self, policy: Policy, rng: np.random.Generator, deterministic: bool) -> None:
        if not policy.is_recurrent:
            raise ValueError(f"{policy.path}: not a recurrent policy")
        self.policy, self.rng, self.deterministic = policy, rng, deterministic
        self.memory = policy.initial_memory(1)
        self.next_step: int | None = None  #: the step whose pose advances the memory next

    def on_pose(self, step: int, state: np.ndarray) -> tuple[str, np.ndarray | None]:
        if step == 0:
            event = "run_start"
            self.memory[...] = 0.0
        elif self.next_step is None:
            return "no_history", None
        elif step > self.next_step:
            self.next_step = None  # steps next_step .. step - 1 are missing
            return "gap", None
        elif step < self.next_step:
            return "stale", None
        else:
            event = "acted"
        a = self.policy.act(
            np.asarray(state, dtype=np.float64)[None],
            None,
            self.rng,
            self.deterministic,
            memory=self.memory,
        )[0]
        self.next_step = step + 1
        return event, a


class LambdaByStep:
    """The multipliers an expert policy pairs with poses, keyed by step (never by count).

    Multipliers belong to a run (the identity the sim draws); one of step 0 of another run
    starts that run and forgets the old one's. :meth:`add` says what became of a multiplier:
    ``stored``, ``run_start``, ``repeated`` (the same values again: a re-send), ``stale`` (a
    step already answered), ``conflict`` (other values for a step already held: refused) or
    ``other_run`` (a step > 0 of a run that is not the current one).
    """

    def __init__(self) -> None:
        self.run: int | None = None
        self.answered = -1  #: the last step of the current run that was acted on
        self.lambdas: dict[int, np.ndarray] = {}

    def add(self, run: int, step: int, lam: np.ndarray) -> str:
        event = "stored"
        if run != self.run:
            if step != 0 and self.run is not None:
                return "other_run"
            # step 0 of a new run, or the first multiplier this node sees (it joined a run)
            event = "run_start" if step == 0 else event
            self.run, self.answered = run, -1
            self.lambdas.clear()
        if step <= self.answered:
            return "stale"
        held = self.lambdas.get(step)
        if held is not None:
            return "repeated" if np.array_equal(held, lam) else "conflict"
        self.lambdas[step] = lam
        return event

    def take(self, step: int) -> np.ndarray | None:
        """The multiplier of ``step`` (the pose of that step is answered with it), or None."""
        lam = self.lambdas.get(step)
        if lam is not None:
            self.answered = step
            for s in [s for s in self.lambdas if s <= step]:
                del self.lambdas[s]
        return lam
