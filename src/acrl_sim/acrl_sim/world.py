"""World model of the thesis task (chapter 3), vectorised over a batch of agents.

No ROS imports: the simulator node, the gymnasium environments, the evaluation and the
demo generator all step this one model.

Conventions
-----------
* A state is ``s = (x, y)`` in the square ``[0, size]^2``; a batch is an ``(N, 2)`` array.
* An action is a direction; the world normalises it to unit length and moves
  ``s' = clip(s + step_length * a / |a|, 0, size)``. A zero-length action does not move.
* The constraint reward of a state is ``r_i(s) = 1`` inside region ``i`` (a closed disc),
  else 0; the objective reward ``r_0`` is a constant from the config (0 in the thesis).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

#: Shortest action treated as a direction; anything shorter is a zero action.
MIN_ACTION_NORM = 1e-8


class ConfigError(ValueError):
    """A task config file that cannot be used (the message names the file and the key)."""


@dataclass(frozen=True)
class Region:
    """A disc the agent must spend at least ``requirement`` of its time in."""

    name: str
    center: tuple[float, float]
    radius: float
    requirement: float


@dataclass(frozen=True)
class DualConfig:
    """Dual dynamics of Algorithm 2: step size ``eta`` and epoch length ``epoch`` (T_0)."""

    eta: float = 0.1
    epoch: int = 1


@dataclass(frozen=True)
class AugmentationConfig:
    """Algorithm 1 training: lambda range per episode, its observation scale, episode length."""

    lambda_max: float = 10.0
    lambda_scale: float = 10.0
    episode_steps: int = 40


@dataclass(frozen=True)
class TaskConfig:
    """Everything that defines the task; :func:`load_task_config` reads it from YAML."""

    size: float = 10.0
    step_length: float = 0.5
    objective_reward: float = 0.0
    regions: tuple[Region, ...] = (
        Region("red", (2.5, 7.5), 2.0, 0.4),
        Region("blue", (7.5, 2.5), 2.0, 0.4),
    )
    dual: DualConfig = field(default_factory=DualConfig)
    augmentation: AugmentationConfig = field(default_factory=AugmentationConfig)
    source: str = "<defaults>"

    @property
    def num_regions(self) -> int:
        return len(self.regions)

    @property
    def requirements(self) -> np.ndarray:
        return np.array([r.requirement for r in self.regions], dtype=np.float64)

    @property
    def centers(self) -> np.ndarray:
        return np.array([r.center for r in self.regions], dtype=np.float64)

    @property
    def radii(self) -> np.ndarray:
        return np.array([r.radius for r in self.regions], dtype=np.float64)

    @property
    def region_names(self) -> list[str]:
        return [r.name for r in self.regions]

    def to_dict(self) -> dict[str, Any]:
        """The config as plain data (the YAML layout), for metadata and hashing."""
        return {
            "world": {
                "size": self.size,
                "step_length": self.step_length,
                "objective_reward": self.objective_reward,
                "regions": [
                    {
                        "name": r.name,
                        "center": list(r.center),
                        "radius": r.radius,
                        "requirement": r.requirement,
                    }
                    for r in self.regions
                ],
            },
            "dual": {"eta": self.dual.eta, "epoch": self.dual.epoch},
            "augmentation": {
                "lambda_max": self.augmentation.lambda_max,
                "lambda_scale": self.augmentation.lambda_scale,
                "episode_steps": self.augmentation.episode_steps,
            },
        }


def default_task_config_path() -> Path:
    """The installed (or source-tree) ``task.yaml`` holding the thesis values."""
    here = Path(__file__).resolve().parent.parent / "config" / "task.yaml"
    if here.is_file():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("acrl_sim")) / "config" / "task.yaml"
    except Exception:  # noqa: BLE001 - no ament index: fall back to the defaults path
        return here


def _take(section: dict, key: str, kind: type, where: str, default: Any) -> Any:
    if key not in section:
        return default
    value = section[key]
    try:
        if kind is int and (isinstance(value, bool) or int(value) != value):
            raise TypeError
        return kind(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where}.{key}: expected {kind.__name__}, got {value!r}") from None


def _check_keys(section: Any, allowed: set[str], where: str) -> dict:
    if section is None:
        return {}
    if not isinstance(section, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(section).__name__}")
    unknown = sorted(set(section) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(str, unknown))}")
    return section


def task_config_from_dict(data: dict, source: str = "<dict>") -> TaskConfig:
    """Validate plain data in the ``task.yaml`` layout; unknown keys are errors."""
    try:
        return _task_config_from_dict(data, source)
    except ConfigError as exc:
        raise ConfigError(f"{source}: {exc}") from None


def _task_config_from_dict(data: dict, source: str) -> TaskConfig:
    d = TaskConfig()
    top = _check_keys(data, {"world", "dual", "augmentation"}, "<top>")
    w = _check_keys(
        top.get("world"), {"size", "step_length", "objective_reward", "regions"}, "world"
    )
    size = _take(w, "size", float, "world", d.size)
    step = _take(w, "step_length", float, "world", d.step_length)
    r0 = _take(w, "objective_reward", float, "world", d.objective_reward)
    if not (size > 0 and step > 0 and np.isfinite(size) and np.isfinite(step)):
        raise ConfigError("world: size and step_length must be positive")
    regions = d.regions
    if "regions" in w:
        raw = w["regions"]
        if not isinstance(raw, list) or not raw:
            raise ConfigError("world.regions: expected a non-empty list")
        parsed = []
        for i, reg in enumerate(raw):
            where = f"world.regions[{i}]"
            reg = _check_keys(reg, {"name", "center", "radius", "requirement"}, where)
            for key in ("center", "radius", "requirement"):
                if key not in reg:
                    raise ConfigError(f"{where}: missing key {key}")
            center = reg["center"]
            if not (isinstance(center, list) and len(center) == 2):
                raise ConfigError(f"{where}.center: expected [x, y]")
            radius = _take(reg, "radius", float, where, None)
            req = _take(reg, "requirement", float, where, None)
            if radius <= 0 or not 0 <= req <= 1:
                raise ConfigError(f"{where}: radius must be > 0, requirement in [0, 1]")
            parsed.append(
                Region(
                    str(reg.get("name", f"region_{i + 1}")),
                    (float(center[0]), float(center[1])),
                    radius,
                    req,
                )
            )
        regions = tuple(parsed)
    dl = _check_keys(top.get("dual"), {"eta", "epoch"}, "dual")
    dual = DualConfig(
        eta=_take(dl, "eta", float, "dual", d.dual.eta),
        epoch=_take(dl, "epoch", int, "dual", d.dual.epoch),
    )
    if dual.eta <= 0 or dual.epoch < 1:
        raise ConfigError("dual: eta must be > 0 and epoch >= 1")
    au = _check_keys(
        top.get("augmentation"), {"lambda_max", "lambda_scale", "episode_steps"}, "augmentation"
    )
    aug = AugmentationConfig(
        lambda_max=_take(au, "lambda_max", float, "augmentation", d.augmentation.lambda_max),
        lambda_scale=_take(au, "lambda_scale", float, "augmentation", d.augmentation.lambda_scale),
        episode_steps=_take(au, "episode_steps", int, "augmentation", d.augmentation.episode_steps),
    )
    if aug.lambda_max <= 0 or aug.lambda_scale <= 0 or aug.episode_steps < 1:
        raise ConfigError("augmentation: lambda_max, lambda_scale, episode_steps must be > 0")
    return TaskConfig(size, step, r0, regions, dual, aug, source)


def read_yaml(path: Path, what: str = "config") -> Any:
    """A YAML file's data; :class:`ConfigError` naming the file if unreadable or invalid."""
    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read {what} ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None


def load_task_config(path: str | os.PathLike | None = None) -> TaskConfig:
    """Read a task config; ``None`` or ``""`` gives the installed thesis defaults."""
    p = Path(path) if path else default_task_config_path()
    return task_config_from_dict(read_yaml(p, "task config") or {}, str(p))


class World:
    """The task's dynamics and rewards for a batch of agents (pure numpy, no state)."""

    def __init__(self, config: TaskConfig | None = None) -> None:
        self.config = config or TaskConfig()
        self._centers = self.config.centers
        self._radii_sq = self.config.radii**2
        self.requirements = self.config.requirements

    @property
    def num_regions(self) -> int:
        return self.config.num_regions

    def random_states(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` start positions drawn uniformly in the square."""
        return rng.uniform(0.0, self.config.size, size=(n, 2))

    @staticmethod
    def unit_actions(actions: np.ndarray) -> np.ndarray:
        """Normalise directions to unit length; shorter than ``MIN_ACTION_NORM`` gives 0."""
        a = np.asarray(actions, dtype=np.float64)
        norm = np.linalg.norm(a, axis=-1, keepdims=True)
        safe = np.where(norm < MIN_ACTION_NORM, 1.0, norm)
        return np.where(norm < MIN_ACTION_NORM, 0.0, a / safe)

    def step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``s' = clip(s + step_length * a/|a|, 0, size)`` for every agent of the batch."""
        moved = np.asarray(states, dtype=np.float64) + self.config.step_length * self.unit_actions(
            actions
        )
        return np.clip(moved, 0.0, self.config.size)

    def constraint_rewards(self, states: np.ndarray) -> np.ndarray:
        """``r_i(s) = 1`` inside region ``i``: shape ``(..., m)`` of 0.0/1.0."""
        s = np.asarray(states, dtype=np.float64)
        d2 = ((s[..., None, :] - self._centers) ** 2).sum(axis=-1)
        return (d2 <= self._radii_sq).astype(np.float64)

    def lagrangian_rewards(self, constraint_rewards: np.ndarray, lambdas: np.ndarray) -> np.ndarray:
        """``r_lambda = r_0 + sum_i lambda_i (r_i - c_i)`` (eq. 2.6), batched."""
        return self.config.objective_reward + (
            np.asarray(lambdas) * (np.asarray(constraint_rewards) - self.requirements)
        ).sum(axis=-1)
