"""Learners that train at the expert's budget side by side with it. No ROS.

The baselines' budget is the expert's transitions, known only once the expert has stopped at
its criterion. Rather than wait for it (one core idle on a 2-core machine while the expert
trains), they train beside it, paced: the expert (the lead, :class:`Lead`) writes its count of
transitions to a pace file as it goes and its final count when it ends; a follower
(:class:`Follow`) takes a step only once the lead has taken it, and stops where the lead
stopped. SB3 trains after every step it collects (``train_freq`` 1), so a follower stopped
before collecting at N has trained exactly as ``learn(N)`` does: the same weights, whatever the
machine's load (the test compares them).

The pace file is one JSON object, ``{"env_steps": n, "final": bool}`` or ``{"abort": reason}``
once the lead has failed, replaced atomically.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback


class PaceError(RuntimeError):
    """The lead failed, or a follower's steps do not fall on the lead's."""


class Stopped(Exception):
    """A follower has reached the lead's final count (``env_steps``)."""

    def __init__(self, env_steps: int) -> None:
        super().__init__(env_steps)
        self.env_steps = env_steps


def write(path: Path, env_steps: int = 0, final: bool = False, abort: str | None = None) -> None:
    """Replace the pace file (the lead's progress, or why it failed)."""
    state = {"abort": abort} if abort is not None else {"env_steps": env_steps, "final": final}
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, path)


class Lead(BaseCallback):
    """The expert's side: its transitions every ``every_steps`` of its steps, and its final
    count."""

    def __init__(self, path: Path, every_steps: int = 16) -> None:
        super().__init__()
        self.path, self.every_steps = Path(path), every_steps

    def _on_training_start(self) -> None:
        self.every = self.next = self.every_steps * self.training_env.num_envs

    def _on_step(self) -> bool:
        if self.num_timesteps >= self.next:
            write(self.path, self.num_timesteps)
            self.next = self.num_timesteps + self.every
        return True

    def _on_training_end(self) -> None:
        write(self.path, self.num_timesteps, final=True)


class Follow(BaseCallback):
    """A baseline's side: before each step, wait until the lead has taken it; raise
    :class:`Stopped` once the lead has ended at this learner's count."""

    def __init__(self, path: Path, poll_s: float = 0.05) -> None:
        super().__init__()
        self.path, self.poll_s = Path(path), poll_s
        self.known = 0  #: transitions the lead is known to have taken

    def _on_rollout_start(self) -> None:
        need = self.num_timesteps + self.training_env.num_envs
        while self.known < need:
            state = json.loads(self.path.read_text())
            if "abort" in state:
                raise PaceError(f"the expert failed ({state['abort']}): no budget to train at")
            self.known = state["env_steps"]
            if state["final"]:
                if self.num_timesteps == self.known:
                    raise Stopped(self.known)
                if self.num_timesteps > self.known or self.known % self.training_env.num_envs:
                    raise PaceError(
                        f"paced at {self.num_timesteps} transitions, the expert stopped at "
                        f"{self.known}: their steps differ (num_envs)"
                    )
                return
            if self.known < need:
                time.sleep(self.poll_s)

    def _on_step(self) -> bool:
        return True
