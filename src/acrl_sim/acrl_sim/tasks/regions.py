"""``regions``: the thesis's task (chapter 3) as a task of the API, over :class:`World`.

The state is the position ``(x, y)``; the action a direction in ``[-1, 1]^2`` that the world
moves along at unit length; the constraints are the discs' indicators of the state landed in,
``r_i(s') = 1[s' in disc i]`` (as the training environment of Algorithm 1 rewards them); the
objective is the config's constant ``objective_reward`` (0 in the thesis, so the task has no
objective). The config is ``task.yaml``'s layout, read by :func:`acrl_sim.world.load_task_config`.

The thesis pipeline (``gail_trainer.pipeline.main_job``) keeps its own evaluation, which counts
``r_i(s_t)`` for t = 0 .. T-1 (the start included, as the thesis's fig. 7); the task pipeline
counts every task's transitions, ``r_i(s_{t+1})``, so the same policy's fractions differ by at
most 1/T per run between the two.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from acrl_sim.tasks.api import Disc, Task, TaskError, TaskSpec, TopView
from acrl_sim.world import ConfigError, TaskConfig, World, task_config_from_dict


class RegionsTask(Task):
    """The thesis's point in a square with time-in-disc requirements."""

    name: ClassVar[str] = "regions"
    state_names = ("x", "y")
    action_names = ("dx", "dy")
    objective_name = "objective"
    step_period = 0.1

    def __init__(self, config: TaskConfig | None = None) -> None:
        self.world_config = config or TaskConfig()
        c = self.world_config
        self.constraint_names = tuple(c.region_names)
        self.has_objective = c.objective_reward != 0.0
        spec = TaskSpec(
            requirements=tuple(c.requirements.tolist()),
            eta=c.dual.eta,
            epoch=c.dual.epoch,
            lambda_max=c.augmentation.lambda_max,
            lambda_scale=c.augmentation.lambda_scale,
            episode_steps=c.augmentation.episode_steps,
            run_steps=5000,
            reward_floor=0.1,
        )
        super().__init__(spec, c.source)
        self.world = World(c)

    @classmethod
    def from_config(cls, data: dict | None, source: str = "<dict>") -> RegionsTask:
        body = {k: v for k, v in (data or {}).items() if k != "task"}
        try:
            return cls(task_config_from_dict(body, source))
        except ConfigError as exc:
            raise TaskError(str(exc)) from None

    def config(self) -> dict[str, Any]:
        return self.world_config.to_dict()

    def to_dict(self) -> dict[str, Any]:
        return {"task": self.name, **self.world_config.to_dict()}

    @property
    def dual_requirements(self) -> np.ndarray:
        return self.requirements  # the thesis's Algorithm 2 tracks c itself

    @property
    def action_low(self) -> np.ndarray:
        return -np.ones(2)

    @property
    def action_high(self) -> np.ndarray:
        return np.ones(2)

    def reset(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return self.world.random_states(rng, n)

    def step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        return self.world.step(states, actions)

    def constraint_rewards(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        return self.world.constraint_rewards(s2)

    def objective_reward(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        return np.full(len(s), self.world_config.objective_reward)

    def features(self, states: np.ndarray) -> np.ndarray:
        return np.asarray(states, dtype=np.float64) / self.world_config.size

    def top_view(self) -> TopView:
        c = self.world_config
        discs = tuple(Disc(r.name, r.center, r.radius) for r in c.regions)
        return TopView(0, 1, (0.0, c.size, 0.0, c.size), discs=discs)
