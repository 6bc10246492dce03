"""A third task written only against the task API: a pendulum held upright on a torque budget.

Run it through the whole offline pipeline (expert, baselines, distillers, report) with

    PYTHONPATH=examples ./run.sh --task pendulum_budget:PendulumBudgetTask

* state (theta, omega): angle from upright (rad) and angular velocity (rad/s);
* action u in [-2, 2] N m, held for dt = 0.05 s (gymnasium's Pendulum-v1 dynamics);
* objective r_0 = cos(theta'): 1 upright, -1 hanging;
* requirement ``budget``: r_1 = 1 - (u / u_max)^2, with c_1 = 0.75, i.e. the mean squared torque
  may be at most a quarter of the largest's: swinging up costs budget, holding costs little.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from acrl_sim.tasks.api import SPEC_KEYS, Task, TaskSpec, check_keys, parse_spec, take

SPEC = TaskSpec(
    requirements=(0.75,),
    eta=0.5,
    lambda_max=4.0,
    lambda_scale=4.0,
    episode_steps=200,
    run_steps=1000,
    reward_floor=1.0,
)


class PendulumBudgetTask(Task):
    name: ClassVar[str] = "pendulum_budget"
    state_names = ("theta", "omega")
    action_names = ("torque",)
    constraint_names = ("budget",)
    objective_name = "upright"
    step_period = 0.05

    def __init__(self, spec: TaskSpec = SPEC, max_torque: float = 2.0, source: str = "<defaults>"):
        super().__init__(spec, source)
        self.max_torque = max_torque

    @classmethod
    def from_config(cls, data: dict | None, source: str = "<dict>") -> PendulumBudgetTask:
        top = check_keys(data, SPEC_KEYS | {"task", "max_torque"}, "<top>")
        return cls(parse_spec(top, SPEC, 1), take(top, "max_torque", float, 2.0), source)

    def config(self) -> dict[str, Any]:
        return {"max_torque": self.max_torque}

    @property
    def action_low(self) -> np.ndarray:
        return np.array([-self.max_torque])

    @property
    def action_high(self) -> np.ndarray:
        return np.array([self.max_torque])

    def reset(self, rng: np.random.Generator, n: int) -> np.ndarray:
        return np.stack([rng.uniform(-np.pi, np.pi, n), rng.uniform(-1.0, 1.0, n)], axis=1)

    def step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        th, om, u = states[:, 0], states[:, 1], actions[:, 0]
        g, m, length, dt = 10.0, 1.0, 1.0, self.step_period
        om2 = np.clip(
            om + (3 * g / (2 * length) * np.sin(th) + 3.0 / (m * length**2) * u) * dt, -8.0, 8.0
        )
        th2 = np.angle(np.exp(1j * (th + om2 * dt)))
        return np.stack([th2, om2], axis=1)

    def objective_reward(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        return np.cos(s2[:, 0])

    def constraint_rewards(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        return 1.0 - (a[:, :1] / self.max_torque) ** 2

    @property
    def feature_names(self) -> tuple[str, ...]:
        return ("cos_theta", "sin_theta", "omega")

    def features(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64).reshape(-1, 2)
        return np.stack([np.cos(s[:, 0]), np.sin(s[:, 0]), s[:, 1] / 8.0], axis=1)
