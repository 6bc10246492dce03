"""Which task ``--task`` names, and its config: the one place a task is chosen.

``--task`` takes a built-in name (``regions``, the thesis's; ``diff_drive``; ``gym``), a task
registered by an installed package under the entry-point group ``acrl.tasks``, or
``module:Class`` for a :class:`~acrl_sim.tasks.api.Task` subclass on the Python path.
``--task-config FILE`` is a YAML file of that task's keys; a top-level ``task: NAME`` in it
chooses the task when ``--task`` is not given. Anything wrong is one :class:`TaskError` line.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points
from pathlib import Path

import yaml

from acrl_sim.tasks.api import Task, TaskError

BUILTIN = {
    "regions": "acrl_sim.tasks.regions:RegionsTask",
    "diff_drive": "acrl_sim.tasks.diff_drive:DiffDriveTask",
    "gym": "acrl_sim.tasks.gym_adapter:GymTask",
    "half_cheetah_velocity": "acrl_sim.tasks.half_cheetah:HalfCheetahVelocityTask",
}
ENTRY_POINT_GROUP = "acrl.tasks"


def task_names() -> list[str]:
    """Every name ``--task`` accepts without a ``module:Class``."""
    return sorted(set(BUILTIN) | {ep.name for ep in entry_points(group=ENTRY_POINT_GROUP)})


def _import(target: str, spec: str) -> type[Task]:
    module, _, attr = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except ImportError as exc:
        raise TaskError(f"--task {spec}: cannot import {module} ({exc})") from None
    except AttributeError:
        raise TaskError(f"--task {spec}: {module} has no {attr}") from None
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise TaskError(f"--task {spec}: {target} is not a subclass of acrl_sim.tasks.api.Task")
    return cls


def task_class(spec: str) -> type[Task]:
    """The class a ``--task`` value names."""
    if spec in BUILTIN:
        return _import(BUILTIN[spec], spec)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        if ep.name == spec:
            return _import(ep.value, spec)
    if ":" in spec:
        return _import(spec, spec)
    raise TaskError(f"--task {spec}: unknown (one of {', '.join(task_names())}, or module:Class)")


def read_task_config(path: str | Path) -> dict:
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise TaskError(f"{p}: cannot read the task config ({exc.strerror})") from None
    except yaml.YAMLError as exc:
        raise TaskError(f"{p}: not valid YAML ({exc.__class__.__name__})") from None
    if data is not None and not isinstance(data, dict):
        raise TaskError(f"{p}: expected a mapping of the task's keys")
    return data or {}


def load_task(spec: str | None = None, config: str | Path | None = None) -> Task:
    """The task ``spec`` (default: the config's ``task:`` key, else ``regions``) with the keys
    of ``config`` over its defaults."""
    data = read_task_config(config) if config else {}
    named = data.get("task")
    if spec and named and named != spec:
        raise TaskError(f"{config}: is a config of task {named!r}, not of --task {spec}")
    cls = task_class(spec or named or "regions")
    try:
        task = cls.from_config(data or None, str(config) if config else "<defaults>")
    except TaskError:
        raise
    except (TypeError, ValueError, KeyError) as exc:
        raise TaskError(f"--task {spec}: its config cannot be used ({exc!r})") from None
    if not isinstance(task, Task):
        raise TaskError(f"--task {spec}: from_config did not return a Task")
    return task
