"""The sweep's grid: the grid file's format, its checks, and every trial resolved from it.

One module owns this contract, for the runner (:mod:`gail_trainer.pipeline.sweep`) and the
report (:mod:`gail_trainer.report.sweep_report`); the file format is in the runner's docstring.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path
from typing import Any

from acrl_sim.world import (
    ConfigError,
    TaskConfig,
    load_task_config,
    read_yaml,
    task_config_from_dict,
)

#: stage -> the stages it needs, in pipeline order
STAGES = {
    "expert": [],
    "baseline": [],
    "demos": ["expert"],
    "gail": ["expert", "demos"],
    "recurrent": ["expert", "demos"],
}
#: method label in the results -> (its stage, its evaluation file in the trial folder)
METHODS = {
    "expert": ("expert", "eval_expert/evaluation.json"),
    "baseline": ("baseline", "eval_baseline/evaluation.json"),
    "gail": ("gail", "eval_distilled/comparison.json"),
    "recurrent": ("recurrent", "eval_recurrent/comparison.json"),
}
TRIAL_RESULT = "trial_result.json"  #: written last by a trial that finished
GRID_FILE = "acrl_grid.json"  #: the resolved grid an experiment folder was started with
_GRID_KEYS = {"name", "profile", "stages", "seeds", "task", "task_config", "set", "grid"}
#: the stages of a task-API grid: the task pipeline's offline job, whole
TASK_STAGES = ["task_job"]
#: the region of a task-API grid's rows that holds the objective (no requirement, no lambda)
OBJECTIVE_REGION = "objective"
#: the task-API methods, from the job's summary
TASK_METHODS = ("expert", "primal_dual", "unconstrained", "recurrent", "memoryless")


@dataclasses.dataclass
class Grid:
    name: str
    profile: str
    stages: list[str]
    seeds: list[int]
    task_config: str | None
    fixed: dict[str, Any]
    axes: dict[str, list[Any]]
    source: str
    task: str | None = None  #: a task of the task API (None: the thesis task)

    def points(self) -> list[dict[str, Any]]:
        """Every trial's values: the axes' product (first axis slowest), then the seed."""
        names = list(self.axes)
        out = []
        for values in itertools.product(*(self.axes[n] for n in names)):
            for seed in self.seeds:
                out.append({**dict(zip(names, values, strict=True)), "seed": seed})
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain data (``Grid(**d)`` rebuilds it), for Tune's trial config and the hash (a
        thesis-task grid's without ``task``, as before the task API)."""
        d = dataclasses.asdict(self)
        if d["task"] is None:
            del d["task"]
        return d


def load_grid(path: str | Path) -> Grid:
    """Read and check a grid file (every trial resolved once); :class:`ConfigError` names the
    file and the key."""
    from gail_trainer.pipeline.main_job import PROFILES

    p = Path(path)
    data = read_yaml(p, "grid")
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a mapping")
    unknown = set(data) - _GRID_KEYS
    if unknown:
        raise ConfigError(f"{p}: unknown key(s) {sorted(unknown)} (known: {sorted(_GRID_KEYS)})")
    name = str(data.get("name") or p.stem)
    if not name.replace("-", "").replace("_", "").isalnum():
        raise ConfigError(f"{p}: name {name!r}: letters, digits, - and _ only")
    task = data.get("task")
    if task is not None:
        return _load_task_grid(p, data, name)
    profile = data.get("profile", "quick")
    if profile not in PROFILES:
        raise ConfigError(f"{p}: profile {profile!r} is not one of {sorted(PROFILES)}")
    stages = data.get("stages", ["expert"])
    if not isinstance(stages, list) or not stages or any(s not in STAGES for s in stages):
        raise ConfigError(f"{p}: stages must be a list of {list(STAGES)}, got {stages!r}")
    needed = {d for s in stages for d in STAGES[s]} | set(stages)
    stages = [s for s in STAGES if s in needed]  # prerequisites added, pipeline order
    seeds, fixed, axes, task_config = _grid_parts(p, data)
    grid = Grid(name, profile, stages, seeds, task_config, fixed, axes, str(p.resolve()))
    for point in grid.points():
        resolve(grid, point)
    return grid


def _grid_parts(p: Path, data: dict[str, Any]) -> tuple[list[int], dict, dict, str | None]:
    """A grid file's seeds, ``set``, ``grid`` and task file, checked."""
    seeds = data.get("seeds", [0])
    if not isinstance(seeds, list) or not seeds or not all(type(s) is int for s in seeds):
        raise ConfigError(f"{p}: seeds must be a list of integers, got {seeds!r}")
    fixed = data.get("set") or {}
    axes = data.get("grid") or {}
    if not isinstance(fixed, dict) or not isinstance(axes, dict):
        raise ConfigError(f"{p}: set and grid must be mappings")
    for key, values in axes.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"{p}: grid.{key} must be a non-empty list")
    both = set(fixed) & set(axes)
    if both:
        raise ConfigError(f"{p}: {sorted(both)} both in set and in grid")
    task_config = data.get("task_config")
    if task_config is not None:
        task_config = str((p.parent / task_config).resolve())
    return seeds, fixed, axes, task_config


def _load_task_grid(p: Path, data: dict[str, Any], name: str) -> Grid:
    if "stages" in data:
        raise ConfigError(f"{p}: stages: a task-API grid runs the task pipeline's offline job")
    seeds, fixed, axes, task_config = _grid_parts(p, data)
    profile = str(data.get("profile", "default"))
    grid = Grid(
        name,
        profile,
        TASK_STAGES,
        seeds,
        task_config,
        fixed,
        axes,
        str(p.resolve()),
        str(data["task"]),
    )
    for point in grid.points():
        resolve_task(grid, point)
    return grid


@dataclasses.dataclass
class TaskTrial:
    """One point of a task-API grid resolved: the task and the task pipeline's settings."""

    task: Any  #: an ``acrl_sim.tasks.api.Task``
    task_config: str | None
    cfg: dict[str, Any]
    seed: int


def resolve_task(grid: Grid, point: dict[str, Any]) -> TaskTrial:
    from acrl_sim.tasks.api import TaskError
    from acrl_sim.tasks.registry import load_task
    from gail_trainer.pipeline.profiles import config_dir, load_profile

    values = {**grid.fixed, **{k: v for k, v in point.items() if k != "seed"}}
    where = f"{Path(grid.source).name}: point {point}"
    task_file = values.pop("task.config", None)
    if task_file is not None:
        task_file = str((Path(grid.source).parent / task_file).resolve())
    # one CPU per trial: its stages one after another
    sets = [f"seed={point['seed']}", "graph_steps=0", "eta=false", "workers=1"]
    for key, value in values.items():
        head, _, rest = key.partition(".")
        if head != "job" or not rest:
            raise ConfigError(f"{where}: {key}: unknown (a task-API grid: task.config, job.*)")
        sets.append(f"{rest}={json.dumps(value)}")
    task_file = task_file or grid.task_config
    try:
        task = load_task(grid.task, task_file)
        cfg = load_profile(config_dir() / "task_pipeline.yaml", grid.profile, sets)
    except (TaskError, ConfigError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return TaskTrial(task, task_file, cfg, point["seed"])


@dataclasses.dataclass
class Trial:
    """One point resolved: the task and every stage's settings."""

    task: TaskConfig
    prof: dict[str, Any]
    expert_cfg: dict[str, Any]
    gail_cfg: dict[str, Any]
    rec_cfg: dict[str, Any]
    seed: int


def resolve(grid: Grid, point: dict[str, Any]) -> Trial:
    from gail_trainer.pipeline.main_job import PROFILES, trainer_configs

    values = {**grid.fixed, **{k: v for k, v in point.items() if k != "seed"}}
    where = f"{Path(grid.source).name}: point {point}"
    task_file = values.pop("task.config", None)
    if task_file is not None:
        task_file = str((Path(grid.source).parent / task_file).resolve())
    task_dict = load_task_config(task_file or grid.task_config).to_dict()
    prof = dict(PROFILES[grid.profile])
    sets: dict[str, list[str]] = {"expert": [], "gail": [], "recurrent": []}
    for key, value in values.items():
        head, _, rest = key.partition(".")
        if head == "task":
            _set_task(task_dict, rest, value, where)
        elif head == "job":
            if rest not in prof or rest.endswith("_set") or rest in sets:
                keys = sorted(k for k in prof if not k.endswith("_set") and k not in sets)
                raise ConfigError(f"{where}: job.{rest}: unknown (known: {', '.join(keys)})")
            if type(value) is not type(prof[rest]):
                raise ConfigError(f"{where}: job.{rest}: expected {type(prof[rest]).__name__}")
            prof[rest] = value
        elif head in sets and rest:
            sets[head].append(f"{rest}={json.dumps(value)}")
        else:
            raise ConfigError(
                f"{where}: {key}: unknown (task.*, job.*, expert.*, gail.*, recurrent.*)"
            )
    task = task_config_from_dict(task_dict, where)
    try:
        expert_cfg, gail_cfg, rec_cfg = trainer_configs(
            prof, point["seed"], sets["expert"], sets["gail"], sets["recurrent"]
        )
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return Trial(task, prof, expert_cfg, gail_cfg, rec_cfg, point["seed"])


def _set_task(task: dict[str, Any], key: str, value: Any, where: str) -> None:
    regions = task["world"]["regions"]
    names = [r["name"] for r in regions]
    if key == "requirement":
        for r in regions:
            r["requirement"] = value
    elif key in ("eta", "epoch"):
        task["dual"][key] = value
    elif key.endswith(".requirement") and key.split(".")[0] in names:
        regions[names.index(key.split(".")[0])]["requirement"] = value
    else:
        raise ConfigError(
            f"{where}: task.{key}: unknown (task.requirement, task.<region>.requirement with "
            f"regions {names}, task.eta, task.epoch, task.config)"
        )


def point_label(point: dict[str, Any]) -> str:
    """A trial folder's readable part: ``requirement=0.3,seed=0``."""
    parts = [
        f"{k.rsplit('.', 1)[-1] if k != 'task.config' else 'task'}={v}" for k, v in point.items()
    ]
    text = ",".join(parts)
    return "".join(c if c.isalnum() or c in "=,._-" else "_" for c in text)[:80]
