"""``gym``: any ``gymnasium.Env`` with a Box action space whose ``info`` carries the constraint
rewards, as a task of the API (offline stages only: its dynamics are a black box).

The config names the environment and where its constraint rewards are::

    task: gym
    env: CartPole-v1            # a gymnasium id, or "module:callable" returning an Env
    env_kwargs: {}
    constraints:                 # either the env's own rewards r_i ...
      key: constraint_rewards    # info[key]: a number or a sequence of m numbers
      names: [stay_left]
    requirements: [0.3]
    # ... or a Safety-Gymnasium style cost: r_1 = -info["cost"], c_1 = -budget_rate
    # constraints: {key: cost, cost_budget_rate: 0.025}

The state is the env's observation (flattened), the policy's features the same. Runs of
``run_steps`` steps continue across the env's own episode ends (it is reset and the run goes on
with the same lambda), so a run's averages always cover ``run_steps`` transitions.
"""

from __future__ import annotations

import dataclasses
import importlib
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from acrl_sim.tasks.api import (
    SPEC_KEYS,
    BatchSim,
    Task,
    TaskError,
    TaskSpec,
    check_keys,
    parse_spec,
    take,
)

DEFAULT_SPEC = TaskSpec(requirements=(), eta=0.1, episode_steps=200, run_steps=1000)


def make_env(env: str, kwargs: dict[str, Any]) -> gym.Env:
    """A gymnasium env from an id or from ``module:callable``."""
    try:
        if ":" in env and not env.startswith("gymnasium"):
            module, attr = env.split(":", 1)
            return getattr(importlib.import_module(module), attr)(**kwargs)
        return gym.make(env, **kwargs)
    except (ImportError, AttributeError, gym.error.Error, TypeError) as exc:
        raise TaskError(f"env {env!r}: cannot make it ({exc.__class__.__name__}: {exc})") from None


class GymTask(Task):
    """A gymnasium env as a task: rewards from ``info``, stepped by :class:`GymSim`."""

    name: ClassVar[str] = "gym"

    def __init__(
        self,
        env: str,
        env_kwargs: dict[str, Any],
        key: str,
        names: tuple[str, ...],
        spec: TaskSpec,
        cost_budget_rate: float | None = None,
        source: str = "<dict>",
    ) -> None:
        self.env_name, self.env_kwargs, self.key = env, dict(env_kwargs), key
        self.cost_budget_rate = cost_budget_rate
        self.constraint_names = names
        probe = make_env(env, self.env_kwargs)
        if not isinstance(probe.action_space, gym.spaces.Box):
            raise TaskError(
                f"env {env!r}: the action space must be a Box, got {probe.action_space}"
            )
        self._low = np.asarray(probe.action_space.low, dtype=np.float64).ravel()
        self._high = np.asarray(probe.action_space.high, dtype=np.float64).ravel()
        obs_dim = int(np.prod(probe.observation_space.shape))
        probe.close()
        self.state_names = tuple(f"obs_{i}" for i in range(obs_dim))
        self.action_names = tuple(f"a_{i}" for i in range(len(self._low)))
        super().__init__(spec, source)

    @classmethod
    def from_config(cls, data: dict | None, source: str = "<dict>") -> GymTask:
        try:
            top = check_keys(
                data, SPEC_KEYS | {"task", "env", "env_kwargs", "constraints"}, "<top>"
            )
            if "env" not in top:
                raise TaskError("env: missing (a gymnasium id or module:callable)")
            env = str(top["env"])
            kwargs = check_keys(
                top.get("env_kwargs"), set(top.get("env_kwargs") or {}), "env_kwargs"
            )
            con = check_keys(
                top.get("constraints"), {"key", "names", "cost_budget_rate"}, "constraints"
            )
            key = str(con.get("key", "constraint_rewards"))
            budget = take(con, "cost_budget_rate", float, None, "constraints")
            if key == "cost" or budget is not None:
                if budget is None:
                    raise TaskError("constraints: a cost key needs cost_budget_rate")
                names: tuple[str, ...] = tuple(map(str, con.get("names", ["cost"])))
                spec_data = {**top, "requirements": [-budget] * len(names)}
            else:
                names = tuple(map(str, take(con, "names", list, ["constraint"], "constraints")))
                spec_data = top
            spec = parse_spec(
                spec_data,
                dataclasses.replace(DEFAULT_SPEC, requirements=(0.0,) * len(names)),
                len(names),
            )
            return cls(env, kwargs, key, names, spec, budget, source)
        except TaskError as exc:
            raise TaskError(f"{source}: {exc}") from None

    def config(self) -> dict[str, Any]:
        con: dict[str, Any] = {"key": self.key, "names": list(self.constraint_names)}
        if self.cost_budget_rate is not None:
            con["cost_budget_rate"] = self.cost_budget_rate
        return {"env": self.env_name, "env_kwargs": self.env_kwargs, "constraints": con}

    @property
    def action_low(self) -> np.ndarray:
        return self._low

    @property
    def action_high(self) -> np.ndarray:
        return self._high

    def constraint_values(self, info: dict[str, Any]) -> np.ndarray:
        """r_i of one step from the env's ``info`` (a cost key gives r = -cost)."""
        if self.key not in info:
            raise TaskError(
                f"env {self.env_name!r}: info has no {self.key!r} (keys {sorted(info)})"
            )
        v = np.asarray(info[self.key], dtype=np.float64).reshape(-1)
        if len(v) != self.num_constraints:
            raise TaskError(
                f"info[{self.key!r}]: {len(v)} value(s), the task has {self.num_constraints}"
            )
        return -v if self.cost_budget_rate is not None else v

    def reset(self, rng: np.random.Generator, n: int) -> np.ndarray:
        raise TaskError("a gym task is stepped by its envs (make_sim), not by reset/step")

    step = reset  # type: ignore[assignment]

    def make_sim(self, n: int, seed: int) -> GymSim:
        return GymSim(self, n, seed)


class GymSim(BatchSim):
    """N gymnasium envs stepped one after another; an env whose episode ends is reset."""

    def __init__(self, task: GymTask, n: int, seed: int) -> None:
        self.task, self.n = task, n
        self.rng = np.random.default_rng(seed)
        self.envs = [make_env(task.env_name, task.env_kwargs) for _ in range(n)]
        self._seed = seed
        self._resets = 0
        self.infos: list[dict[str, Any]] = [{} for _ in range(n)]  # each env's last info
        self.states = np.stack([self._reset_one(i) for i in range(n)])

    def _reset_one(self, i: int) -> np.ndarray:
        obs, _ = self.envs[i].reset(seed=self._seed * 1_000_003 + self._resets)
        self._resets += 1
        return np.asarray(obs, dtype=np.float64).ravel()

    def reset(self, idx: np.ndarray | None = None) -> np.ndarray:
        for i in range(self.n) if idx is None else idx:
            self.states[i] = self._reset_one(int(i))
        return self.states

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = self.task.clip_actions(actions)
        r0 = np.empty(self.n)
        r = np.empty((self.n, self.task.num_constraints))
        s2 = np.empty_like(self.states)
        for i, env in enumerate(self.envs):
            obs, rew, term, trunc, info = env.step(a[i].astype(env.action_space.dtype))
            r0[i], r[i] = float(rew), self.task.constraint_values(info)
            self.infos[i] = info
            s2[i] = self._reset_one(i) if (term or trunc) else np.asarray(obs).ravel()
        self.states = s2
        return s2, r0, r
