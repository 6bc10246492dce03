"""The task contract: a constrained MDP that every stage of the task pipeline takes. No ROS.

A task is the CMDP of the thesis's chapter 2, *maximise V_0(pi) subject to V_i(pi) >= c_i*,
where V_i is the per-run average of a reward r_i(s, a, s'). A subclass of :class:`Task` gives

* the state and action spaces (``state_names``, ``action_low`` / ``action_high``);
* the dynamics ``step(states, actions)``, batched over ``(N, state_dim)`` numpy arrays and
  free of hidden state, and the reset distribution ``reset(rng, n)``;
* the objective reward ``objective_reward(s, a, s')`` (``(N,)``; a task without an objective
  returns zeros and sets ``has_objective = False``) and the constraint rewards
  ``constraint_rewards(s, a, s')`` (``(N, m)``), with the requirements c_i, the dual step
  eta and epoch T_0, and the lambda range of Algorithm 1 (:class:`TaskSpec`, from YAML);
* the policy's input ``features(states)``, a function of the state alone, so that a node that
  receives the state can compute it;
* how it is drawn (:meth:`top_view`: a 2-D view where there is one) and which ROS message types
  carry its state and its action on the graph (``state_message`` / ``action_message``).

Tasks whose dynamics are a black box (a ``gymnasium.Env``) override :meth:`make_sim`; every
stage steps a task through the :class:`BatchSim` it returns, never through ``step`` directly.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces


class TaskError(ValueError):
    """A task or task config that cannot be used (the message names what and where)."""


@dataclass(frozen=True)
class TaskSpec:
    """What every task's YAML holds beside its own keys: requirements, dual dynamics, the
    lambda sampling of Algorithm 1 and the length of an evaluation run."""

    requirements: tuple[float, ...]
    eta: float = 0.1
    epoch: int = 1
    lambda_max: float = 10.0
    lambda_scale: float = 10.0
    episode_steps: int = 40
    run_steps: int = 5000
    #: the Lagrangian reward of a training episode is divided by ``reward_floor + sum(lambda)``
    reward_floor: float = 1.0
    #: execution margin delta: Algorithm 2 tracks c_i + delta (capped at 1 for a fraction), while
    #: every criterion judges c_i. A run's average is c_i + delta - lambda_T / (eta T) unless
    #: lambda reaches 0, so a binding requirement is met per run once delta >= lambda_T/(eta T).
    #: For a fixed lambda it shifts the Lagrangian by a constant, so training is unchanged.
    margin: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return {
            "requirements": list(self.requirements),
            "dual": {"eta": self.eta, "epoch": self.epoch, "margin": self.margin},
            "augmentation": {
                "lambda_max": self.lambda_max,
                "lambda_scale": self.lambda_scale,
                "episode_steps": self.episode_steps,
                "reward_floor": self.reward_floor,
            },
            "run_steps": self.run_steps,
        }


SPEC_KEYS = {"requirements", "dual", "augmentation", "run_steps"}


def _number(value: Any, kind: type, where: str) -> Any:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TaskError(f"{where}: expected {kind.__name__}, got {value!r}")
    if kind is int and int(value) != value:
        raise TaskError(f"{where}: expected int, got {value!r}")
    out = kind(value)
    if not np.isfinite(out):
        raise TaskError(f"{where}: expected a finite number, got {value!r}")
    return out


def take(section: dict, key: str, kind: type, default: Any, where: str = "") -> Any:
    """``section[key]`` as ``kind`` (or ``default``); a :class:`TaskError` naming the key."""
    if key not in section:
        return default
    name = f"{where}.{key}" if where else key
    if kind in (int, float):
        return _number(section[key], kind, name)
    if kind is list:
        value = section[key]
        if not isinstance(value, list):
            raise TaskError(f"{name}: expected a list, got {value!r}")
        return value
    return kind(section[key])


def check_keys(section: Any, allowed: set[str], where: str) -> dict:
    """A mapping with only ``allowed`` keys (None: empty)."""
    if section is None:
        return {}
    if not isinstance(section, dict):
        raise TaskError(f"{where}: expected a mapping, got {type(section).__name__}")
    unknown = sorted(map(str, set(section) - allowed))
    if unknown:
        raise TaskError(f"{where}: unknown key(s) {', '.join(unknown)}")
    return section


def parse_spec(data: dict, default: TaskSpec, m: int) -> TaskSpec:
    """The :class:`TaskSpec` keys of a task config over ``default``; ``m`` requirements."""
    req = default.requirements
    if "requirements" in data:
        raw = take(data, "requirements", list, None)
        req = tuple(_number(v, float, f"requirements[{i}]") for i, v in enumerate(raw))
    if len(req) != m:
        raise TaskError(f"requirements: expected {m} value(s), got {len(req)}")
    dual = check_keys(data.get("dual"), {"eta", "epoch", "margin"}, "dual")
    aug = check_keys(
        data.get("augmentation"),
        {"lambda_max", "lambda_scale", "episode_steps", "reward_floor"},
        "augmentation",
    )
    spec = TaskSpec(
        requirements=req,
        eta=take(dual, "eta", float, default.eta, "dual"),
        epoch=take(dual, "epoch", int, default.epoch, "dual"),
        margin=take(dual, "margin", float, default.margin, "dual"),
        lambda_max=take(aug, "lambda_max", float, default.lambda_max, "augmentation"),
        lambda_scale=take(aug, "lambda_scale", float, default.lambda_scale, "augmentation"),
        episode_steps=take(aug, "episode_steps", int, default.episode_steps, "augmentation"),
        reward_floor=take(aug, "reward_floor", float, default.reward_floor, "augmentation"),
        run_steps=take(data, "run_steps", int, default.run_steps),
    )
    if spec.eta <= 0 or spec.epoch < 1 or spec.margin < 0:
        raise TaskError("dual: eta must be > 0, epoch >= 1 and margin >= 0")
    if spec.lambda_max <= 0 or spec.lambda_scale <= 0 or spec.episode_steps < 1:
        raise TaskError("augmentation: lambda_max, lambda_scale and episode_steps must be > 0")
    if spec.reward_floor <= 0 or spec.run_steps < 1:
        raise TaskError("augmentation.reward_floor and run_steps must be > 0")
    return spec


@dataclass(frozen=True)
class Disc:
    """A disc drawn in a top view: a region to be in (``kind`` region) or to avoid (hazard)."""

    name: str
    center: tuple[float, float]
    radius: float
    kind: str = "region"


@dataclass(frozen=True)
class TopView:
    """How a task is drawn from above: which state entries are x and y (and the heading, if
    any), the extent, and the discs."""

    x: int
    y: int
    extent: tuple[float, float, float, float]  #: x_min, x_max, y_min, y_max
    heading: int | None = None
    discs: tuple[Disc, ...] = ()
    path: tuple[tuple[float, float], ...] = ()  #: a route drawn as a line (a patrol loop)


class BatchSim:
    """N copies of a task stepped together: the one way every stage steps a task.

    ``reset(idx)`` draws new starts for agents ``idx`` (all when None); ``step(actions)``
    returns ``(next_states, r0 (N,), r (N, m))`` and keeps the next states. The default steps
    the task's pure functions; a black-box task (a gymnasium env) overrides it."""

    def __init__(self, task: Task, n: int, rng: np.random.Generator) -> None:
        self.task, self.n, self.rng = task, n, rng
        self.states = task.reset(rng, n)

    def reset(self, idx: np.ndarray | None = None) -> np.ndarray:
        if idx is None:
            self.states = self.task.reset(self.rng, self.n)
        elif len(idx):
            self.states[idx] = self.task.reset(self.rng, len(idx))
        return self.states

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = self.task.clip_actions(actions)
        s2 = self.task.step(self.states, a)
        r0 = self.task.objective_reward(self.states, a, s2)
        r = self.task.constraint_rewards(self.states, a, s2)
        self.states = s2
        return s2, r0, r

    def features(self) -> np.ndarray:
        return self.task.features(self.states)


class Task:
    """Base class of a task: subclasses set the class attributes and implement the methods
    marked below; ``from_config`` builds one from its YAML data (unknown keys are errors)."""

    #: the name ``--task`` takes (the registry's key)
    name: ClassVar[str] = "task"
    #: the names of the state's entries and the action's, in order
    state_names: tuple[str, ...] = ()
    action_names: tuple[str, ...] = ()
    #: the names of the constraints (one requirement each) and of the objective
    constraint_names: tuple[str, ...] = ()
    objective_name: str = "objective"
    has_objective: bool = True
    #: seconds of sim time per step (the graph's stamps)
    step_period: float = 0.1
    #: the graph's message types for the state and the action (see ``acrl_sim.task_graph``)
    state_message: ClassVar[str] = "geometry_msgs/PoseStamped"
    action_message: ClassVar[str] = "geometry_msgs/Vector3Stamped"

    def __init__(self, spec: TaskSpec, source: str = "<defaults>") -> None:
        self.spec, self.source = spec, source
        self.requirements = np.asarray(spec.requirements, dtype=np.float64)
        if len(self.requirements) != len(self.constraint_names):
            raise TaskError(
                f"{source}: {len(self.constraint_names)} constraints "
                f"{list(self.constraint_names)}, {len(self.requirements)} requirements"
            )

    # ----- what a subclass implements -------------------------------------------------------
    @classmethod
    def from_config(cls, data: dict | None, source: str = "<dict>") -> Task:
        """A task from its YAML data (None: the defaults)."""
        raise NotImplementedError

    def reset(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` start states ``(n, state_dim)``."""
        raise NotImplementedError

    def step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """The next states of a batch (actions already within the bounds)."""
        raise NotImplementedError

    def objective_reward(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        return np.zeros(len(s))

    def constraint_rewards(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def features(self, states: np.ndarray) -> np.ndarray:
        """The policy's input for states ``(N, state_dim)``: ``(N, len(feature_names))``."""
        return np.asarray(states, dtype=np.float64)

    @property
    def feature_names(self) -> tuple[str, ...]:
        return self.state_names

    def config(self) -> dict[str, Any]:
        """The task's own keys (beside the spec's), as in its YAML."""
        return {}

    def top_view(self) -> TopView | None:
        return None

    def benchmark(self, summary: dict[str, Any]) -> dict[str, Any] | None:
        """An evaluation's figures (per-run lists, as ``evaluate`` returns them) in a published
        benchmark's units, for a task that is one (None: the task has no benchmark)."""
        return None

    #: a benchmark's published figures: rows of {"algorithm", "steps", "return", "cost", ...}
    published: ClassVar[tuple[dict[str, Any], ...]] = ()

    # ----- provided -------------------------------------------------------------------------
    @property
    def dual_requirements(self) -> np.ndarray:
        """What Algorithm 2 tracks: c_i + margin, capped at 1 where c_i is at most 1."""
        c = self.requirements + self.spec.margin
        return np.where(self.requirements <= 1.0, np.minimum(c, 1.0), c)

    @property
    def state_dim(self) -> int:
        return len(self.state_names)

    @property
    def action_dim(self) -> int:
        return len(self.action_names)

    @property
    def num_constraints(self) -> int:
        return len(self.constraint_names)

    @property
    def action_low(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def action_high(self) -> np.ndarray:
        raise NotImplementedError

    @property
    def action_space(self) -> spaces.Box:
        low, high = self.action_low.astype(np.float32), self.action_high.astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def clip_actions(self, actions: np.ndarray) -> np.ndarray:
        a = np.asarray(actions, dtype=np.float64).reshape(-1, self.action_dim)
        return np.clip(a, self.action_low, self.action_high)

    def make_sim(self, n: int, seed: int) -> BatchSim:
        """``n`` copies stepped together, seeded."""
        return BatchSim(self, n, np.random.default_rng(seed))

    def to_dict(self) -> dict[str, Any]:
        """The whole config as plain data (metadata, hashing, the policy file's check)."""
        return {"task": self.name, **self.config(), **self.spec.to_dict()}
