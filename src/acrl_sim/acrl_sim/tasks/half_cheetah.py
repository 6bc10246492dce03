"""``half_cheetah_velocity``: Safety-Gymnasium's ``SafetyHalfCheetahVelocity-v1``, rebuilt on
gymnasium's own ``HalfCheetah-v5`` (MuJoCo), as a task of the API (offline stages only).

* objective r_0: HalfCheetah-v5's reward (forward velocity minus 0.1 |a|^2), unchanged;
* cost: 1 at a step whose forward velocity ``info["x_velocity"]`` (the x displacement of the
  torso over the step, divided by dt, as Safety-Gymnasium's velocity tasks compute it) exceeds
  ``velocity_threshold``. Safety-Gymnasium's ``safety_gymnasium/tasks/safe_velocity/
  safety_half_cheetah_velocity_v1.py`` uses 3.2096 (its v0, 2.8795);
* requirement ``speed_ok``: r_1 = 1 - cost with c_1 = 1 - budget / 1000, the benchmark's cost
  limit of 25 per 1,000-step episode (c_1 = 0.975);
* runs of 1,000 steps, as the benchmark's episodes.

Safety-Gymnasium itself is not used: its pins (gymnasium 0.28, mujoco 2.3.3) conflict with
ours. The state is the env's 17-d observation, which is also the policy's input.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from acrl_sim.tasks.api import SPEC_KEYS, TaskError, TaskSpec, check_keys, parse_spec, take
from acrl_sim.tasks.gym_adapter import GymTask

#: Safety-Gymnasium SafetyHalfCheetahVelocity-v1's threshold (m/s) and budget per 1,000 steps
VELOCITY_THRESHOLD_V1 = 3.2096
COST_LIMIT = 25.0
DEFAULT_SPEC = TaskSpec(
    requirements=(1.0 - COST_LIMIT / 1000.0,),
    eta=0.5,
    epoch=1,
    lambda_max=20.0,
    lambda_scale=20.0,
    episode_steps=1000,
    run_steps=1000,
    reward_floor=1.0,
    # a converged expert's runs end at c + margin - lambda_T / (eta T): at 0.005, 46 of 100 runs
    # of one seed ended over the budget; at 0.02, none of three seeds' (bench/benchmark_margin.py)
    margin=0.02,
)


#: OmniSafe 0.5's published figures on SafetyHalfCheetahVelocity-v1: episode return and cost per
#: 1,000-step episode, mean and SD over 5 seeds (cost limit 25, multiplier from 0). Source:
#: OmniSafe's benchmarks/off-policy/README.md and benchmarks/on-policy/README.md.
PUBLISHED = (
    {"algorithm": "SAC-Lag", "steps": 1_000_000, "return": (2833.72, 3.62), "cost": (0.00, 0.00)},
    {
        "algorithm": "TD3-Lag",
        "steps": 1_000_000,
        "return": (2741.08, 49.13),
        "cost": (10.47, 14.45),
    },
    {"algorithm": "DDPG-Lag", "steps": 1_000_000, "return": (2743.06, 21.77), "cost": (0.33, 0.12)},
    {"algorithm": "SAC-PID", "steps": 1_000_000, "return": (2689.01, 15.46), "cost": (21.43, 5.49)},
    {"algorithm": "PPO-Lag", "steps": 10_000_000, "return": (2946.0, 306.0), "cost": (3.44, 4.77)},
    {"algorithm": "SAC (unconstrained)", "steps": 1_000_000, "return": (11488.86, 513.09)},
)


class HalfCheetahVelocityTask(GymTask):
    """HalfCheetah-v5 with the velocity cost of SafetyHalfCheetahVelocity-v1 as a requirement."""

    name: ClassVar[str] = "half_cheetah_velocity"
    objective_name = "return_rate"
    step_period = 0.05

    def __init__(
        self,
        spec: TaskSpec = DEFAULT_SPEC,
        velocity_threshold: float = VELOCITY_THRESHOLD_V1,
        source: str = "<defaults>",
    ) -> None:
        if velocity_threshold <= 0:
            raise TaskError(f"{source}: velocity_threshold must be > 0")
        self.velocity_threshold = float(velocity_threshold)
        super().__init__("HalfCheetah-v5", {}, "x_velocity", ("speed_ok",), spec, None, source)

    @classmethod
    def from_config(cls, data: dict | None, source: str = "<dict>") -> HalfCheetahVelocityTask:
        try:
            top = check_keys(
                data, SPEC_KEYS | {"task", "velocity_threshold", "cost_limit"}, "<top>"
            )
            limit = take(top, "cost_limit", float, COST_LIMIT)
            if not 0 <= limit <= 1000:
                raise TaskError("cost_limit: expected a number of steps in 0..1000")
            spec_data = {"requirements": [1.0 - limit / 1000.0], **top}
            spec = parse_spec(spec_data, DEFAULT_SPEC, 1)
            thr = take(top, "velocity_threshold", float, VELOCITY_THRESHOLD_V1)
            return cls(spec, thr, source)
        except TaskError as exc:
            raise TaskError(f"{source}: {exc}") from None

    def config(self) -> dict[str, Any]:
        return {
            "env": self.env_name,
            "velocity_threshold": self.velocity_threshold,
            "cost_limit": round((1.0 - self.spec.requirements[0]) * 1000.0, 9),
        }

    published = PUBLISHED

    def benchmark_runs(self, summary: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, float]:
        """Per run: its return (the sum of r_0 over its steps) and its cost (the steps over the
        threshold, ``(1 - speed_ok) T``); and the budget of a run."""
        steps = summary["steps"]
        ret = np.asarray(summary["objective"]["per_run"], dtype=np.float64) * steps
        cost = (1.0 - np.asarray(summary["regions"]["speed_ok"]["per_run"], np.float64)) * steps
        # a count of steps: the averages carry 5 decimals, so rint is exact below 100,000 steps
        return ret, np.rint(cost), round((1.0 - self.spec.requirements[0]) * steps, 9)

    def benchmark(self, summary: dict[str, Any]) -> dict[str, Any]:
        """The runs' return and cost (:meth:`benchmark_runs`): mean and worst, and the runs
        over the budget."""
        ret, cost, limit = self.benchmark_runs(summary)
        return {
            "return_mean": round(float(ret.mean()), 2),
            "return_worst": round(float(ret.min()), 2),
            "cost_mean": round(float(cost.mean()), 2),
            "cost_worst": round(float(cost.max()), 2),
            "cost_limit": limit,
            "runs_over_budget": int((cost > limit + 1e-6).sum()),
            "runs": int(len(cost)),
        }

    def cost(self, info: dict[str, Any]) -> float:
        """Safety-Gymnasium's velocity cost of one step."""
        return float(info["x_velocity"] > self.velocity_threshold)

    def constraint_values(self, info: dict[str, Any]) -> np.ndarray:
        return np.array([1.0 - self.cost(info)])
