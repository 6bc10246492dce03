"""The task job: every offline stage of A-CRL on any task of the API, then the report.

    python -m gail_trainer.task_pipeline.job --task diff_drive [--task-config FILE]
        [--profile default] [--set KEY=VALUE ...] [--out out] [--seed 0] [--force]

(``./run.sh --task NAME`` runs it.) Stages, each skipped when its output exists with the same
config hash (``--force`` redoes them):

1. ``expert``: A-CRL (SAC on (s, lambda), Algorithm 1), stopped at its confirmed criterion;
2. ``primal_dual`` and ``unconstrained``: SAC-Lagrangian and SAC on r_0, at the expert's budget
   (with ``workers`` > 1, side by side with the expert, paced by it: :mod:`pace`);
3. ``evaluate``: the three under Algorithm 2 over ``final_runs`` runs (seeded, fresh seeds);
4. ``demos``: the expert's runs, the distillers' data (``demos.npz``);
5. ``recurrent`` and ``memoryless``: the two lambda-free policies, evaluated the same way;
6. ``graph_<policy>``: the live graph (task sim, dual updater, task policy as DDS processes)
   with the expert, then the recurrent and the memoryless policy swapped in by the policy
   node's ``policy`` parameter, ``graph_steps`` steps each, recorded into
   ``bags/graph_<policy>`` and checked step by step against the offline core; its averages
   against the evaluation's runs (z-scores). Skipped with ``graph_steps=0`` or for a task
   whose dynamics are a black box (``gym``);
7. ``report``: ``summary.json``, ``report.md`` and the figures in ``out/<task>/``.

A bad task, config or profile is one line on stderr and exit 2, with nothing written.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import shutil
import sys
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import PolicyFileError, save_policy
from acrl_policy.task_policy import load_task_policy
from acrl_sim.launch import LaunchError
from acrl_sim.tasks.api import Task, TaskError
from acrl_sim.tasks.gym_adapter import GymTask
from acrl_sim.tasks.registry import load_task
from acrl_sim.world import ConfigError
from gail_trainer.pipeline.profiles import config_dir, content_hash, load_profile
from gail_trainer.task_pipeline import distill, integrator, learners, pace, report
from gail_trainer.task_pipeline.evaluate import TaskRollout, evaluate

#: the seed offset of the final evaluations (training's evaluations use others)
FINAL_SEED = 1


class Stages:
    """Resumable stages in one folder: a stage's record ``NAME.stage.json`` holds its hash."""

    def __init__(self, out: Path, force: bool) -> None:
        self.out, self.force = out, force
        self.timings: dict[str, float] = {}

    def run_many(
        self, items: list[tuple[str, Any, Callable[..., dict[str, Any]], tuple]], workers: int
    ) -> dict[str, dict[str, Any]]:
        """Stages ``(name, key, fn, args)`` that do not depend on each other; those not up to
        date run ``fn(*args)`` in up to ``workers`` processes at once (one torch thread
        each), or here when ``workers`` is 1. A key may be a function of the results of the
        stages before it in ``items`` (a stage paced by an earlier one): such a stage runs."""
        results: dict[str, dict[str, Any]] = {}
        todo = []
        for name, key, fn, args in items:
            held = None if callable(key) else self._held(name, key)
            if held is not None:
                results[name] = held
            else:
                todo.append((name, key, fn, args))
        if workers > 1 and len(todo) > 1:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(min(workers, len(todo)), mp_context=ctx) as pool:
                t0 = time.monotonic()
                print(f"[{', '.join(n for n, *_ in todo)}] running side by side", flush=True)
                futures = {n: (k, pool.submit(fn, *args)) for n, k, fn, args in todo}
                for name, (key, fut) in futures.items():
                    key = key(results) if callable(key) else key
                    results[name] = self._record(name, key, fut.result(), t0)
        else:
            for name, key, fn, args in todo:
                results[name] = self.run(name, key, lambda f=fn, a=args: f(*a))
        return results

    def stale(self, name: str, key: Any) -> bool:
        """Whether stage ``name`` must run (no record with ``key``'s hash, or ``--force``)."""
        record = self.out / f"{name}.stage.json"
        if self.force or not record.exists():
            return True
        return json.loads(record.read_text()).get("hash") != content_hash(key)

    def _held(self, name: str, key: Any) -> dict[str, Any] | None:
        if self.stale(name, key):
            return None
        data = json.loads((self.out / f"{name}.stage.json").read_text())
        print(f"[{name}] up to date ({data['hash']})", flush=True)
        self.timings[name] = 0.0
        return data["result"]

    def _record(self, name: str, key: Any, result: dict[str, Any], t0: float) -> dict[str, Any]:
        self.timings[name] = round(time.monotonic() - t0, 1)
        record = self.out / f"{name}.stage.json"
        record.write_text(json.dumps({"hash": content_hash(key), "result": result}) + "\n")
        print(f"[{name}] done in {self.timings[name]:.1f} s", flush=True)
        return result

    def run(self, name: str, key: Any, fn: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        held = self._held(name, key)
        if held is not None:
            return held
        print(f"[{name}] running", flush=True)
        t0 = time.monotonic()
        return self._record(name, key, fn(), t0)


def parse(argv: list[str] | None) -> tuple[argparse.Namespace, Task, dict[str, Any]]:
    ap = argparse.ArgumentParser(prog="task_job", description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default=None, help="NAME or module:Class (default: the config's)")
    ap.add_argument("--task-config", default=None, help="the task's YAML")
    ap.add_argument("--profile", default="default")
    ap.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default="out")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    try:
        task = load_task(args.task, args.task_config)
        cfg = load_profile(config_dir() / "task_pipeline.yaml", args.profile, args.set)
        integrator.trainer("recurrent", cfg)  # a distiller the profile does not name: here
    except (TaskError, ConfigError) as exc:
        print(f"task_job: error: {exc}", file=sys.stderr)
        sys.exit(2)
    if args.seed is not None:
        cfg["seed"] = args.seed
    return args, task, cfg


def _train_stage(
    task: Task,
    cfg: dict[str, Any],
    learner: str,
    budget: int | None,
    out: Path,
    pace_file: Path | None = None,
) -> dict[str, Any]:
    """One SAC learner (a stage; may run in a worker process); paced by ``pace_file``: see
    :func:`learners.train`."""
    _, rep = learners.train(
        task,
        cfg,
        learner,
        budget,
        out / f"{learner}.json",
        out / f"{learner}.train.csv",
        out / "tb" / learner,
        pace_file,
    )
    keys = ("env_steps", "wall_s", "env_steps_per_s", "reached_criterion_at", "exported_env_steps")
    return {k: rep[k] for k in keys} | {"multiplier_final": rep.get("multiplier_final")}


def _distil_stage(
    task: Task, cfg: dict[str, Any], kind: str, demo_path: Path, out: Path
) -> dict[str, Any]:
    """One lambda-free distiller from the saved demos (a stage; may run in a worker process)."""
    demo, ref = distill.load_demos(demo_path)
    policy, rep = integrator.trainer(kind, cfg)(
        task, demo, cfg, load_task_policy(out / "expert.json", task), ref
    )
    save_policy(policy, out / f"{kind}.json")
    return {
        "wall_s": rep["wall_s"],
        "epochs": len(rep["epochs"]),
        "stopped_at_criterion": rep.get("stopped_at_criterion"),
        "last": rep["epochs"][-1],
    }


def _evaluate(task: Task, path: Path, kind: str, cfg: dict[str, Any]) -> dict[str, Any]:
    policy = load_task_policy(path, task)
    summary, _ = evaluate(
        policy, task, kind, cfg["final_runs"], seed=FINAL_SEED, deterministic=cfg["deterministic"]
    )
    return summary


def run(
    task: Task,
    cfg: dict[str, Any],
    out: Path,
    force: bool = False,
    task_spec: str | None = None,
    task_config: str | None = None,
) -> dict[str, Any]:
    """Every stage; returns the summary (also written to ``out/summary.json``)."""
    out.mkdir(parents=True, exist_ok=True)
    if cfg["eta"]:
        from gail_trainer.task_pipeline.eta import estimate, line

        eta = estimate(task, cfg)
        print(line(eta), flush=True)
        (out / "eta.json").write_text(json.dumps(eta, indent=1) + "\n")
    st = Stages(out, force)
    base = {"task": task.to_dict(), "cfg": cfg}
    t_job = time.monotonic()

    expert_stage = ("expert", base, _train_stage, (task, cfg, "expert", cfg["expert_budget"], out))
    baseline_names = ("primal_dual", "unconstrained")

    def baselines(budget: int) -> list[tuple]:
        return [
            (learner, [base, learner, budget], _train_stage, (task, cfg, learner, budget, out))
            for learner in baseline_names
        ]

    if cfg["baseline_budget"]:  # a fixed budget: the baselines need not wait for the expert
        trained = st.run_many([expert_stage, *baselines(cfg["baseline_budget"])], cfg["workers"])
    elif cfg["workers"] > 1 and st.stale("expert", base):
        # the expert's own transitions, known once it stops: the baselines train beside it,
        # paced by its progress, and stop where it stopped (exactly as if they had waited)
        pace_file = out / "expert.pace.json"
        pace.write(pace_file)
        lead = (
            "expert",
            base,
            _train_stage,
            (task, cfg, "expert", cfg["expert_budget"], out, pace_file),
        )
        paced = [
            (
                learner,
                lambda done, lr=learner: [base, lr, done["expert"]["env_steps"]],
                _train_stage,
                (task, cfg, learner, None, out, pace_file),
            )
            for learner in baseline_names
        ]
        trained = st.run_many([lead, *paced], 1 + len(paced))
        pace_file.unlink()
    else:  # the expert's own transitions, once it has stopped
        trained = st.run_many([expert_stage], 1)
        trained |= st.run_many(baselines(trained["expert"]["env_steps"]), cfg["workers"])
    summaries: dict[str, dict[str, Any]] = {}
    for learner in learners.LEARNERS:
        kind = learners.judged_as(learner)
        summaries[learner] = st.run(
            f"evaluate_{learner}",
            [base, trained[learner]],
            lambda lr=learner, k=kind: _evaluate(task, out / f"{lr}.json", k, cfg),
        )
    expert = load_task_policy(out / "expert.json", task)
    steps = cfg["demo_steps"] or task.spec.run_steps
    demo = distill.demos(expert, task, cfg["demo_runs"], steps, cfg["demo_sampled"])
    ref = distill.reference(expert, task, cfg["demo_runs"], steps)
    demo_path = out / "demos.npz"
    np.savez_compressed(demo_path, **distill.demo_arrays(demo, ref))
    trained |= st.run_many(
        [
            (kind, [base, trained["expert"]], _distil_stage, (task, cfg, kind, demo_path, out))
            for kind in ("recurrent", "memoryless")
        ],
        cfg["workers"],
    )
    for kind, judged in (("recurrent", "recurrent"), ("memoryless", "distilled")):

        def ev(k: str = kind, j: str = judged) -> dict[str, Any]:
            s = _evaluate(task, out / f"{k}.json", j, cfg)
            pol = load_task_policy(out / f"{k}.json", task)
            s["imitation"] = distill.imitation(
                pol, task, ref, cfg["deterministic"], FINAL_SEED + 77
            )
            return s

        summaries[kind] = st.run(f"evaluate_{kind}", [base, trained[kind]], ev)
    graphs: dict[str, Any] = {}
    if cfg["graph_steps"] and not isinstance(task, GymTask):
        from gail_trainer.task_pipeline.graph import run_task_graph, within_sampling_error

        for kind in ("expert", "recurrent", "memoryless"):

            def gr(k: str = kind) -> dict[str, Any]:
                bag = out / "bags" / f"graph_{k}"
                if bag.exists():
                    shutil.rmtree(bag)
                g = run_task_graph(
                    task_spec,
                    out / f"{k}.json",
                    cfg["graph_steps"],
                    bag,
                    task_config,
                    cfg["seed"],
                    log_dir=out / "logs" / k,
                )
                g["z_vs_evaluation"] = within_sampling_error(g, summaries[k])
                return g

            graphs[kind] = st.run(f"graph_{kind}", [base, trained[kind], cfg["graph_steps"]], gr)
    summary = {
        "task": task.to_dict(),
        "profile": cfg,
        "runs": cfg["final_runs"],
        "steps": task.spec.run_steps,
        "policies": summaries,
        "training": trained,
        "graph": graphs,
        "stage_wall_s": st.timings,
        "job_wall_s": round(time.monotonic() - t_job, 1),
        "notes": notes(task, summaries),
    }
    if task.published:  # before report.write drops the per-run lists
        summary["benchmark"] = {k: task.benchmark(v) for k, v in summaries.items()}
    figures = _figures(task, out, cfg, summaries)
    path = report.write(out, task, summary, figures)
    print(report.table(task, summary))
    print(f"report: {path}")
    return summary


def notes(task: Task, s: dict[str, dict[str, Any]]) -> dict[str, str]:
    """What the requirements cost: the expert's objective against unconstrained SAC's."""
    e, u = s["expert"]["objective"]["mean"], s["unconstrained"]["objective"]["mean"]
    out = {}
    if task.has_objective:
        ratio = e / u if u else float("nan")
        out["objective"] = (
            f"the expert's objective is {ratio:.3f} of unconstrained SAC's ({e:.4f} / {u:.4f})"
        )
        broken = [
            n
            for n, r in s["unconstrained"]["regions"].items()
            if r["worst"] < r["requirement"] - 0.01
        ]
        if broken:
            out["unconstrained"] = f"unconstrained SAC misses {', '.join(broken)} in its worst run"
    pd = s["primal_dual"]["regions"]
    below = {n: r["runs_below"] for n, r in pd.items()}
    out["primal_dual"] = "runs below c - 0.01: " + ", ".join(f"{n} {v}" for n, v in below.items())
    return out


def _figures(task: Task, out: Path, cfg: dict[str, Any], summaries: dict) -> list[str]:
    from gail_trainer.task_pipeline.evaluate import rollout

    rollouts: dict[str, TaskRollout] = {}
    for name in ("unconstrained", "primal_dual", "expert", "recurrent"):
        pol = load_task_policy(out / f"{name}.json", task)
        rollouts[name] = rollout(pol, task, 4, seed=FINAL_SEED, deterministic=cfg["deterministic"])
    figures = []
    if report.top_view(task, rollouts, out / "top_view.png"):
        figures.append("top_view.png")
    for name in ("expert", "recurrent"):
        report.time_series(task, name, rollouts[name], out / f"series_{name}.png")
        figures.append(f"series_{name}.png")
    report.per_run(task, summaries, out / "per_run.png")
    figures.append("per_run.png")
    if task.published:
        report.benchmark_per_run(task, summaries, out / "benchmark_per_run.png")
        figures.append("benchmark_per_run.png")
    return figures


def main(argv: list[str] | None = None) -> None:
    args, task, cfg = parse(argv)
    out = Path(args.out) / (
        task.name if args.profile == "default" else f"{task.name}-{args.profile}"
    )
    try:
        run(task, cfg, out, args.force, args.task or task.name, args.task_config)
    except (TaskError, PolicyFileError, LaunchError) as exc:
        print(f"task_job: error: {exc}", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":
    main()
