"""sweep: a grid of tasks, settings and seeds, each point one Ray Tune trial.

    ros2run gail_trainer sweep --grid GRID.yaml [--out out/sweeps] [--workers N]
                                [--address HEAD:6379]
    python -m gail_trainer.pipeline.sweep --grid ...      # the same without ROS

A grid file (``config/sweeps/frontier.yaml`` is the shipped one)::

    name: frontier                 # the experiment folder: OUT/frontier
    profile: quick                 # a main-job profile (budgets of every stage)
    stages: [expert, baseline]     # any of expert, baseline, demos, gail, recurrent
    seeds: [0, 1, 2]
    task_config: null              # a task file (relative to the grid file); null: task.yaml
    set: {expert.total_steps: 200000}          # the same for every trial
    grid: {task.requirement: [0.3, 0.4]}       # every combination, for every seed

**A task of the task API** (``task: NAME|module:Class``, e.g. ``diff_drive``): each trial
runs the task pipeline's offline stages (:mod:`gail_trainer.task_pipeline.job`: the three SAC
learners, their evaluation, demos, both lambda-free distillers; no live graph, no ETA) with a
task-pipeline ``profile`` (default ``default``); ``task_config`` is that task's YAML; ``stages``
is not given. Keys of ``set`` and ``grid`` are then ``task.config`` (a task file) and
``job.<key>`` (a task-pipeline profile key, e.g. ``job.expert_budget``); the results have one
row per policy and requirement, and one for the objective (region ``objective``).

Keys of ``set`` and ``grid`` (the thesis task): ``task.requirement`` (every region's c),
``task.<region>.requirement``, ``task.eta``, ``task.epoch``, ``task.config`` (a task file),
``job.<key>`` (a main-job profile key: ``baseline_steps``, ``demo_runs``, ``eval_runs`` ...),
``expert.<key>``, ``gail.<key>``, ``recurrent.<key>`` (training profile keys). Every trial is
resolved and checked before Ray starts; a bad key or value is one line and exit 2.

Each trial runs its stages in its own Tune trial folder with the main job's own stage functions
(:mod:`gail_trainer.pipeline.main_job`; ``expert`` includes its 100 x 5,000 evaluation, ``gail``
and ``recurrent`` their comparison with the expert; no live graph). Stages keep their markers,
so a retried or resumed trial redoes only unfinished stages. Tune does the rest:

* one CPU per trial (torch on one thread); locally Ray gets ``--workers`` CPUs (default: all),
  with ``--address`` the cluster's;
* a failed trial is retried once (``FailureConfig(max_failures=1)``), a killed worker included;
  a trial that fails twice makes the sweep exit 1 naming the first error (rerun to retry);
* results in Tune's layout under ``OUT/<name>``, each trial's stages in its trial folder (on a
  cluster, OUT must be a folder every host mounts at the same path); Ctrl-C stops, and the same
  command resumes (``Tuner.restore``) without redoing finished trials;
* a progress line per trial event: done / running / failed, and an ETA.

At the end, ``results.csv`` and ``results.md`` (one row per trial, method and region, read
from the trials' own evaluation files) and the figures of
:mod:`gail_trainer.report.sweep_report` are written in ``OUT/<name>``.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from acrl_sim.world import (
    ConfigError,
    TaskConfig,
    load_task_config,
    read_yaml,
    task_config_from_dict,
)
from gail_trainer.pipeline.profiles import content_hash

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


# the trial (runs in a Ray worker) --------------------------------------------------------------


def run_trial(config: dict[str, Any]) -> None:
    """One Tune trial: the grid's stages for ``config['point']`` in the trial's folder, then
    its results reported to Tune and written to ``trial_result.json``."""
    from ray import tune

    # the trial's folder in Tune's storage (OUT/<name>/<trial>), not Tune's local staging copy:
    # on a cluster OUT is a shared folder, so a retry on another host finds the finished stages
    point = config["point"]
    out = Path(config["exp_dir"]) / f"{tune.get_context().get_trial_id()}_{point_label(point)}"
    out.mkdir(parents=True, exist_ok=True)
    done = out / TRIAL_RESULT
    if done.exists():  # finished, but stopped before Tune heard of it: report it again
        tune.report(flat_metrics(json.loads(done.read_text())))
        return
    import ray

    with open(out / "attempts.log", "a") as f:  # one line per start of the work: a retry shows
        f.write(f"{time.time():.3f} pid {os.getpid()} node {ray.util.get_node_ip_address()}\n")
    (out / "worker.pid").write_text(f"{os.getpid()}\n")
    grid = Grid(**config["grid"])
    if grid.task is not None:
        from gail_trainer.task_pipeline import job

        tt = resolve_task(grid, point)
        job.run(tt.task, tt.cfg, out, task_spec=grid.task, task_config=tt.task_config)
    else:
        run_stages(grid.stages, resolve(grid, point), out)
    result = {"point": point, **trial_metrics(out, grid.stages)}
    tmp = out / f".{TRIAL_RESULT}.partial"
    tmp.write_text(json.dumps(result, indent=1) + "\n")
    tmp.replace(done)
    tune.report(flat_metrics(result))


def run_stages(stages: list[str], trial: Trial, out: Path) -> None:
    """The stages through the main job's stage functions (resumable by their markers)."""
    from argparse import Namespace

    from acrl_policy.policy_file import load_policy
    from gail_trainer.pipeline import main_job as mj
    from gail_trainer.report.evaluation import expert_criterion

    task, prof = trial.task, trial.prof
    walls: dict[str, float] = {}
    if "baseline" in stages:
        mj.baseline_stage(out, trial.expert_cfg, prof, task, False, expert_criterion(task))
    if "expert" not in stages:
        return
    st = mj.expert_stage(out, trial.expert_cfg, task, False)
    expert = load_policy(out / "expert.json", task=task)
    mj.evaluate_expert_stage(out, st, expert, prof, task, False)
    if "demos" not in stages:
        return
    st_d = mj.demos_stage(out, st, expert, prof, trial.seed, task, False)
    args = Namespace(force=False, seed=trial.seed)
    shared = (out / "bags" / "demos", st_d, expert, prof, args, task, walls)
    for kind, stage, names, cfg in (
        ("memoryless", "gail", ("gail", "distilled"), trial.gail_cfg),
        ("recurrent", "recurrent", ("recurrent", "recurrent"), trial.rec_cfg),
    ):
        if stage in stages:
            mj.distilled_stages(
                out,
                kind,
                names,
                cfg,
                f"{stage} distilled",
                lambda rep: f"trained in {rep['wall_s']:.1f} s",
                *shared,
                graph=False,
            )


def trial_metrics(out: Path, stages: list[str]) -> dict[str, Any]:
    """Per method the evaluation's per-region figures, read from its file in ``out`` (a task
    grid's: from the job's ``summary.json``, the objective as one more region)."""
    if stages == TASK_STAGES:
        return _task_metrics(out)
    methods = {}
    for label, (stage, rel) in METHODS.items():
        if stage not in stages:
            continue
        data = json.loads((out / rel).read_text())
        ev = data.get("distilled", data)
        methods[label] = {
            "meets_criterion": bool(data["meets_criterion"]),
            "criterion": ev["criterion"]["name"],
            "regions": {
                name: {k: r[k] for k in ("requirement", "mean", "worst", "lambda_final_mean")}
                for name, r in ev["regions"].items()
            },
        }
    return {"methods": methods}


def _task_metrics(out: Path) -> dict[str, Any]:
    policies = json.loads((out / "summary.json").read_text())["policies"]
    methods = {}
    for label in TASK_METHODS:
        s = policies[label]
        regions = {
            name: {k: r[k] for k in ("requirement", "mean", "worst", "lambda_final_mean")}
            for name, r in s["regions"].items()
        }
        o = s["objective"]
        regions[OBJECTIVE_REGION] = {
            "requirement": None,
            "mean": o["mean"],
            "worst": o["worst"],
            "lambda_final_mean": None,
        }
        methods[label] = {
            "meets_criterion": bool(s.get("meets_criterion", False)),
            "criterion": s["criterion"]["name"] if s["criterion"] else "none",
            "regions": regions,
        }
    return {"methods": methods}


def sweep_rows(exp_dir: Path, grid: Grid) -> list[dict[str, Any]]:
    """One row per finished trial, method and region, from the trials' evaluation files, in
    the grid's order of points."""
    order = {json.dumps(p, sort_keys=True): i for i, p in enumerate(grid.points())}
    trials = []
    for folder in finished_trials(exp_dir):
        point = json.loads((folder / TRIAL_RESULT).read_text())["point"]
        trials.append((order.get(json.dumps(point, sort_keys=True), len(order)), folder, point))
    rows = []
    for _, folder, point in sorted(trials, key=lambda t: t[0]):
        axes = {k: v for k, v in point.items() if k != "seed"}
        for method, m in trial_metrics(folder, grid.stages)["methods"].items():
            for region, r in m["regions"].items():
                rows.append(
                    {
                        "trial": folder.name,
                        **axes,
                        "seed": point["seed"],
                        "method": method,
                        "region": region,
                        **{k: r[k] for k in ("requirement", "mean", "worst", "lambda_final_mean")},
                        "meets_criterion": m["meets_criterion"],
                    }
                )
    return rows


def flat_metrics(result: dict[str, Any]) -> dict[str, Any]:
    """Tune's metrics: ``<method>/<region>/<figure>`` and ``<method>/meets``."""
    flat: dict[str, Any] = {}
    for label, m in result["methods"].items():
        flat[f"{label}/meets"] = int(m["meets_criterion"])
        for region, r in m["regions"].items():
            for k in ("mean", "worst", "lambda_final_mean"):
                if r[k] is not None:
                    flat[f"{label}/{region}/{k}"] = r[k]
    return flat


# the driver --------------------------------------------------------------------------------------


def _progress_callback(total: int, concurrency: int):
    from ray import tune

    class Progress(tune.Callback):
        """One line per trial start, finish or failure: done / running / failed, and an ETA
        from the finished trials' mean duration."""

        def __init__(self) -> None:
            self.t0 = time.monotonic()
            self.started: dict[str, float] = {}
            self.durations: list[float] = []
            self.failures = 0
            self.done = 0

        def _line(self, event: str, trial) -> None:
            running = len(self.started)
            elapsed = time.monotonic() - self.t0
            left = total - self.done
            if self.durations and left:
                mean = sum(self.durations) / len(self.durations)
                eta = f"ETA {max(0.0, mean * left / max(1, concurrency)):.0f} s"
            else:
                eta = "ETA after the first trial" if left else "all done"
            print(
                f"[sweep] {event} {trial.trial_id}: {self.done}/{total} done, {running} running, "
                f"{self.failures} failed attempt(s); {elapsed:.0f} s elapsed, {eta}",
                flush=True,
            )

        def on_trial_start(self, iteration, trials, trial, **info) -> None:
            self.started[trial.trial_id] = time.monotonic()
            self._line("started", trial)

        def on_trial_complete(self, iteration, trials, trial, **info) -> None:
            t = self.started.pop(trial.trial_id, None)
            if t is not None:
                self.durations.append(time.monotonic() - t)
            self.done += 1
            self._line("finished", trial)

        def on_trial_error(self, iteration, trials, trial, **info) -> None:
            self.started.pop(trial.trial_id, None)
            self.failures += 1
            self._line("failed", trial)

        def on_trial_recover(self, iteration, trials, trial, **info) -> None:
            self.started.pop(trial.trial_id, None)
            self.failures += 1
            self._line("failed (retrying)", trial)

    return Progress()


class SweepError(RuntimeError):
    """Trials that failed on their retry too (the message names the first error)."""


def finished_trials(exp_dir: Path) -> list[Path]:
    """The trial folders of ``exp_dir`` holding a finished trial's result."""
    return sorted(p.parent for p in exp_dir.glob(f"*/{TRIAL_RESULT}"))


def run_sweep(
    grid: Grid, out: Path, workers: int | None = None, address: str | None = None
) -> Path:
    """Run (or resume) the sweep; returns the experiment folder. Raises
    :class:`KeyboardInterrupt` when interrupted (finished trials are kept), :class:`SweepError`
    when trials failed twice."""
    import ray
    from ray import tune

    from gail_trainer.cluster import ray_session

    exp_dir = out.resolve() / grid.name
    grid_hash = content_hash(grid.to_dict())
    state = exp_dir / GRID_FILE
    if state.exists() and json.loads(state.read_text()).get("hash") != grid_hash:
        raise ConfigError(
            f"{exp_dir}: holds a sweep of another grid (or settings); use another --out or "
            "remove that folder"
        )
    points = grid.points()
    with ray_session(address, workers):
        concurrency = max(1, int(ray.cluster_resources().get("CPU", 1)))
        run_config = tune.RunConfig(
            name=grid.name,
            storage_path=str(exp_dir.parent),
            failure_config=tune.FailureConfig(max_failures=1),
            callbacks=[_progress_callback(len(points), concurrency)],
            verbose=0,
        )
        trainable = tune.with_resources(run_trial, {"cpu": 1})
        if tune.Tuner.can_restore(str(exp_dir)):
            done = len(finished_trials(exp_dir))
            print(f"[sweep] resuming {exp_dir}: {done} of {len(points)} trials finished before")
            tuner = tune.Tuner.restore(str(exp_dir), trainable, resume_errored=True)
        else:
            exp_dir.mkdir(parents=True, exist_ok=True)
            state.write_text(json.dumps({"hash": grid_hash, "grid": grid.to_dict()}, indent=1))
            print(
                f"[sweep] {len(points)} trials ({grid.name}: stages {', '.join(grid.stages)}) "
                f"on {concurrency} CPU(s) -> {exp_dir}",
                flush=True,
            )
            tuner = tune.Tuner(
                trainable,
                param_space={
                    "grid": grid.to_dict(),
                    "exp_dir": str(exp_dir),
                    "point": tune.grid_search(points),
                },
                tune_config=tune.TuneConfig(
                    trial_dirname_creator=lambda t: f"{t.trial_id}_{point_label(t.config['point'])}"
                ),
                run_config=run_config,
            )
        t0 = time.monotonic()
        errors = tuner.fit().errors
        wall = time.monotonic() - t0
    if errors:
        first = str(errors[0]).strip().splitlines()[-1][:300]
        raise SweepError(
            f"{len(errors)} of {len(points)} trials failed twice (first: {first}); their "
            f"error.txt is in their folder under {exp_dir}; rerun the same command to retry them"
        )
    done = finished_trials(exp_dir)
    if len(done) < len(points):
        raise KeyboardInterrupt(
            f"{len(points) - len(done)} of {len(points)} trials did not finish; rerun the same "
            "command to resume"
        )
    print(f"[sweep] {len(points)} trials finished; this invocation's fit took {wall:.1f} s")
    return exp_dir


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", required=True, help="the grid file (YAML)")
    ap.add_argument("--out", default="out/sweeps", help="experiments folder (Tune storage)")
    ap.add_argument("--workers", type=int, default=None, help="local CPUs for Ray (default: all)")
    ap.add_argument("--address", default=None, help="a running Ray cluster, e.g. HEAD:6379")
    args = ap.parse_args(argv)
    try:
        grid = load_grid(args.grid)
        if args.workers is not None and args.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {args.workers}")
    except ConfigError as exc:
        print(f"sweep: error: {exc}", file=sys.stderr)
        sys.exit(2)
    try:
        exp_dir = run_sweep(grid, Path(args.out), args.workers, args.address)
    except ConfigError as exc:
        print(f"sweep: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except SweepError as exc:
        print(f"sweep: error: {exc}", file=sys.stderr)
        sys.exit(1)
    except KeyboardInterrupt as exc:
        print(f"sweep: stopped: {exc or 'interrupted'}", file=sys.stderr)
        sys.exit(130)
    from gail_trainer.report.sweep_report import write_sweep_report

    for line in write_sweep_report(exp_dir, grid, sweep_rows(exp_dir, grid)):
        print(line)


if __name__ == "__main__":
    main()
