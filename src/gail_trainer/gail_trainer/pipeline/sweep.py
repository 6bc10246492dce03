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
import json
import os
import stat
import sys
import time
from pathlib import Path
from typing import Any

from acrl_sim.world import ConfigError
from gail_trainer.pipeline.profiles import content_hash
from gail_trainer.pipeline.sweep_grid import (  # noqa: F401 - the grid's API, from here too
    GRID_FILE,
    METHODS,
    OBJECTIVE_REGION,
    STAGES,
    TASK_METHODS,
    TASK_STAGES,
    TRIAL_RESULT,
    Grid,
    TaskTrial,
    Trial,
    load_grid,
    point_label,
    resolve,
    resolve_task,
)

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
    from acrl_policy.policy_file import load_policy
    from gail_trainer.pipeline import stages as job_stages
    from gail_trainer.report.evaluation import expert_criterion

    task, prof = trial.task, trial.prof
    if "baseline" in stages:
        job_stages.baseline_stage(out, trial.expert_cfg, prof, task, False, expert_criterion(task))
    if "expert" not in stages:
        return
    st = job_stages.expert_stage(out, trial.expert_cfg, task, False)
    expert = load_policy(out / "expert.json", task=task)
    job_stages.evaluate_expert_stage(out, st, expert, prof, task, False)
    if "demos" not in stages:
        return
    st_d = job_stages.demos_stage(out, st, expert, prof, trial.seed, task, False)
    ctx = job_stages.StageContext(out, task, prof, trial.seed)
    demo = job_stages.DemoSet(out / "bags" / "demos", st_d, expert)
    for kind, stage, names, cfg in (
        ("memoryless", "gail", ("gail", "distilled"), trial.gail_cfg),
        ("recurrent", "recurrent", ("recurrent", "recurrent"), trial.rec_cfg),
    ):
        if stage in stages:
            job_stages.distilled_stages(
                ctx,
                kind,
                names,
                cfg,
                f"{stage} distilled",
                lambda rep: f"trained in {rep['wall_s']:.1f} s",
                demo,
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


def check_restorable(exp_dir: Path) -> None:
    """Refuse, as one :class:`ConfigError`, to resume from a sweep folder that someone else
    could have written: ``Tuner.restore`` unpickles what it holds (``tuner.pkl``, the trials'
    states). Every entry under it must be ours, not a symlink, and not writable by group or
    others (the multi-host recipe puts the folder on shared storage)."""
    me = os.geteuid()
    for path in [exp_dir, *sorted(exp_dir.rglob("*"))]:
        st = path.lstat()
        if stat.S_ISLNK(st.st_mode):
            why = "is a symlink"
        elif st.st_uid != me:
            why = f"is owned by uid {st.st_uid}, not {me}"
        elif st.st_mode & 0o022:
            why = f"is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
        else:
            continue
        raise ConfigError(
            f"{path}: {why}; resuming the sweep would unpickle it. Make it yours and "
            "chmod go-w, or use another --out"
        )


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
    if (exp_dir / "tuner.pkl").exists():  # what Tuner.can_restore looks for
        check_restorable(exp_dir)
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
