"""The main job's stages (:mod:`gail_trainer.pipeline.main_job` runs them in order; a
sweep's trial runs some of them): each is resumable (:class:`Stage`, a marker with its config
hash written last), reads what it needs from a :class:`StageContext`, and writes its outputs
under the job's folder. The recurrent training can run in a child process beside the others
(:class:`Alongside`).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy, PolicyFileError, load_policy
from acrl_sim.world import TaskConfig
from gail_trainer.pipeline.profiles import content_hash
from gail_trainer.report import figures
from gail_trainer.report.evaluate import write_json, write_report
from gail_trainer.report.evaluation import BAG_CHECK_RUNS, distilled_criterion, evaluate

#: The evaluation.json layout: a stage made with another version is redone (v2: per-run
#: fractions and criteria from the task).
EVAL_VERSION = "eval-v2"


def fresh_dir(path: Path) -> Path:
    """``path`` emptied: a stage that is redone logs TensorBoard curves of its own run only."""
    shutil.rmtree(path, ignore_errors=True)
    return path


@dataclass
class StageContext:
    """What the stages of one job share: its folder, task, profile and seed, its flags, and the
    wall times the stages fill in (the main job builds it from its arguments, a sweep's trial
    from its point)."""

    out: Path
    task: TaskConfig
    prof: dict[str, Any]
    seed: int
    force: bool = False
    task_config: str | None = None
    foxglove: str | None = None
    foxglove_public: bool = False
    walls: dict[str, float] = field(default_factory=dict)


@dataclass
class DemoSet:
    """The expert and its demonstrations, as the lambda-free policies' stages read them."""

    bag: Path
    stage: Stage
    expert: Policy


class Stage:
    """A resumable stage: ``done()`` when its marker holds the same config hash and its outputs
    exist. The marker is written last, so an interrupted stage is redone."""

    def __init__(
        self, out: Path, name: str, config: Any, force: bool, outputs: tuple[Path, ...] = ()
    ) -> None:
        self.name, self.out, self.outputs = name, out, outputs
        self.marker = out / f".{name}.done.json"
        self.hash = content_hash(config)
        self.force = force
        self.t0 = 0.0

    def done(self) -> bool:
        if self.force or not self.marker.exists():
            return False
        if not all(p.exists() for p in self.outputs):
            return False
        try:
            return json.loads(self.marker.read_text()).get("hash") == self.hash
        except (OSError, json.JSONDecodeError):
            return False

    def __enter__(self) -> Stage:
        print(f"[{self.name}] running", flush=True)
        self.marker.unlink(missing_ok=True)
        self.t0 = time.monotonic()
        return self

    def __exit__(self, exc_type, *_: Any) -> None:
        if exc_type is None:
            wall = round(time.monotonic() - self.t0, 2)
            write_json(self.marker, {"hash": self.hash, "wall_s": wall})
            print(f"[{self.name}] done in {wall:.1f} s", flush=True)

    def wall(self) -> float:
        return json.loads(self.marker.read_text())["wall_s"]


def expert_stage(out: Path, expert_cfg: dict, task, force: bool) -> Stage:
    """1. train_expert with the profile's expert settings -> ``expert.json``."""
    from gail_trainer.expert.train_expert import train_expert

    expert_path = out / "expert.json"
    st = Stage(out, "expert", [expert_cfg, task.to_dict()], force, (expert_path,))
    if not st.done():
        with st:
            _, report = train_expert(
                expert_cfg,
                task,
                expert_path,
                out / "expert.train.csv",
                tensorboard=fresh_dir(out / "tb" / "expert"),
            )
            reached = report["reached_criterion_at"]
            print(
                f"[expert] {report['env_steps']} env steps in {report['wall_s']:.1f} s; "
                + (
                    f"criterion met at {reached['env_steps']} steps"
                    if reached
                    else "criterion not met during training"
                )
                + f"; exported {report['exported']}"
            )
    return st


def evaluate_expert_stage(out: Path, st: Stage, expert, prof: dict, task, force: bool) -> Stage:
    """3. The expert under Algorithm 2 -> ``eval_expert/`` (JSON, figures 5-7)."""
    eval_dir = out / "eval_expert"
    st_ev = Stage(
        out,
        "evaluate_expert",
        [st.hash, prof["eval_runs"], prof["eval_steps"], EVAL_VERSION],
        force,
        (eval_dir / "evaluation.json",),
    )
    if not st_ev.done():
        with st_ev:
            summary, ro = evaluate(expert, task, prof["eval_runs"], prof["eval_steps"], seed=0)
            write_report(expert, task, summary, ro, eval_dir, "A-CRL expert")
    return st_ev


def baseline_stage(out: Path, expert_cfg: dict, prof: dict, task, force: bool, criterion) -> Stage:
    """4. The primal-dual baseline and its evaluation (under ``criterion``, the expert's) ->
    ``baseline.json``, ``eval_baseline/``."""
    from gail_trainer.expert.primal_dual import train_primal_dual

    base_path = out / "baseline.json"
    base_dir = out / "eval_baseline"
    st_b = Stage(
        out,
        "baseline",
        [
            expert_cfg,
            prof["baseline_steps"],
            prof["eval_runs"],
            prof["eval_steps"],
            task.to_dict(),
            EVAL_VERSION,
        ],
        force,
        (base_dir / "evaluation.json",),
    )
    if not st_b.done():
        with st_b:
            base, _ = train_primal_dual(
                expert_cfg,
                task,
                prof["baseline_steps"],
                base_path,
                out / "baseline.train.csv",
                tensorboard=fresh_dir(out / "tb" / "baseline"),
            )
            summary, ro = evaluate(
                base, task, prof["eval_runs"], prof["eval_steps"], seed=0, criterion=criterion
            )
            write_report(base, task, summary, ro, base_dir, "primal-dual baseline")
            trace = np.loadtxt(out / "baseline.train.csv", delimiter=",", skiprows=1, ndmin=2)
            figures.lambda_traces(trace, task, base_dir / "training_lambda.png")
    return st_b


def demos_stage(
    out: Path, st: Stage, expert, prof: dict, seed: int, task, force: bool, workers: int = 1
) -> Stage:
    """2. Expert demonstrations under Algorithm 2 -> the bag ``bags/demos``."""
    from acrl_sim.bag import read_bag
    from gail_trainer.expert.generate_demos import generate_demos

    demos = out / "bags" / "demos"
    demos_json = out / "demos.json"
    st_d = Stage(
        out,
        "demos",
        [st.hash, prof["demo_runs"], prof["demo_steps"], seed],
        force,
        (demos / "metadata.yaml", demos_json),
    )
    if not st_d.done():
        with st_d:
            shutil.rmtree(demos, ignore_errors=True)
            demos.parent.mkdir(parents=True, exist_ok=True)
            rep = generate_demos(
                expert, task, demos, prof["demo_runs"], prof["demo_steps"], seed, workers=workers
            )
            tr = read_bag(demos, task.num_regions)
            rep["time_in_regions"] = dict(
                zip(task.region_names, tr.rewards.mean(0).tolist(), strict=True)
            )
            write_json(demos_json, rep)
    return st_d


def bound_stage(out: Path, st_d: Stage, demos: Path, prof: dict, task, force: bool) -> Stage:
    """9. The memoryless bound: the tabular occupancy imitator counted from the demos, and its
    evaluation -> ``eval_tabular/``."""
    from acrl_sim.bag import read_bag
    from gail_trainer.distill.tabular import tabular_imitator

    tab_dir = out / "eval_tabular"
    st_t = Stage(
        out,
        "bound",
        [st_d.hash, prof["eval_runs"], prof["eval_steps"], "tabular-50x50x16", EVAL_VERSION],
        force,
        (tab_dir / "evaluation.json",),
    )
    if not st_t.done():
        with st_t:
            demo_tr = read_bag(demos, task.num_regions)
            table = tabular_imitator(demo_tr.states, demo_tr.actions, task)
            summary, _ = evaluate(
                table,
                task,
                prof["eval_runs"],
                prof["eval_steps"],
                seed=0,
                criterion=distilled_criterion(task),
            )
            tab_dir.mkdir(parents=True, exist_ok=True)
            write_json(tab_dir / "evaluation.json", {**summary, "kind": "tabular"})
    return st_t


def gail_message(rep: dict[str, Any]) -> str:
    sel = rep["selected"] or rep["history"][-1]
    return (
        f"{rep['env_steps']} env steps in {rep['wall_s']:.1f} s; exported the evaluation at "
        f"{sel['env_steps']} steps"
    )


def recurrent_message(rep: dict[str, Any]) -> str:
    return (
        f"{rep['demo_runs']} demo runs in {rep['wall_s']:.1f} s; exported epoch "
        f"{rep['selected']['epoch']}"
    )


def train_stage(
    out, kind, names, cfg, message, demos, st_d, task, force, run: bool = True
) -> Stage:
    """The stage ``names[0]`` that trains a lambda-free policy of ``kind`` from the demo bag
    into ``names[1].json``; trained here unless done (or ``run`` is false)."""
    from gail_trainer.distill.demos import load_demos
    from gail_trainer.distill.train_distilled import train_to_files

    train_name, file_name = names
    path, report = out / f"{file_name}.json", out / f"{file_name}.report.json"
    st = Stage(out, train_name, [st_d.hash, cfg, task.to_dict()], force, (path, report))
    if run and not st.done():
        with st:
            tb = fresh_dir(out / "tb" / train_name)
            rep = train_to_files(kind, cfg, task, load_demos([str(demos)], task), path, True, tb)
            print(f"[{train_name}] {message(rep)}", flush=True)
    return st


def _train_in_child(log: Path, stage_args: tuple) -> None:
    """A child process's target: :func:`train_stage` with its output in ``log``."""
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    train_stage(*stage_args, force=True)  # started because it was not done


class Alongside:
    """A training stage run by a child process while the job goes on (one core each: every
    trainer here uses one torch thread). :meth:`join` waits and fails the job, naming the log,
    if the child did; the stage's marker, written by the child, records its own wall time,
    and :meth:`join` adds the time the job waited for it (``waited_s``)."""

    def __init__(self, stage: Stage, log: Path, stage_args: tuple) -> None:
        self.stage, self.name, self.log = stage, stage.name, log
        ctx = multiprocessing.get_context("spawn")  # no fork of a process that holds threads
        self.proc = ctx.Process(target=_train_in_child, args=(log, stage_args), daemon=True)
        self.proc.start()
        print(f"[{self.name}] running alongside in process {self.proc.pid}; log {log}", flush=True)

    def join(self) -> None:
        t0 = time.monotonic()
        self.proc.join()
        waited = round(time.monotonic() - t0, 2)
        tail = self.log.read_text(errors="replace").strip().splitlines()[-15:]
        if self.proc.exitcode != 0:
            sys.exit(
                f"main_job: error: the {self.name} training exited with {self.proc.exitcode}; "
                f"{self.log} ends:\n" + "\n".join(tail)
            )
        marker = self.stage.marker
        write_json(marker, {**json.loads(marker.read_text()), "waited_s": waited})
        print("\n".join(line for line in tail if line.startswith(f"[{self.name}]")), flush=True)
        print(f"[{self.name}] the job waited {waited:.1f} s for it", flush=True)

    def stop(self) -> None:
        """End the child if it still runs (the job failed or was interrupted)."""
        if self.proc.is_alive():
            self.proc.terminate()
        self.proc.join()


def distilled_stages(
    ctx: StageContext,
    kind: str,
    names: tuple[str, str],
    cfg: dict[str, Any],
    label: str,
    message,
    demo: DemoSet,
    graph: bool = True,
    trained: bool = False,
) -> None:
    """Three stages of a lambda-free policy of ``kind``: train it from the demo bag
    (``names[0]``, the policy file ``names[1].json``), evaluate it against the expert
    (``evaluate_<names[1]>``) and run it in the live graph (``graph_<names[1]>``; not when
    ``graph`` is false, as in a sweep's trials). ``trained``: the training was done in this
    invocation (by :class:`Alongside`), so ``--force`` does not redo it."""
    from acrl_sim.bag import read_bag
    from gail_trainer.distill.demos import Demos
    from gail_trainer.distill.train_distilled import KINDS
    from gail_trainer.report.compare import compare

    out, task, prof, walls = ctx.out, ctx.task, ctx.prof, ctx.walls
    demos, st_d, expert = demo.bag, demo.stage, demo.expert
    file_name = names[1]
    st = train_stage(out, kind, names, cfg, message, demos, st_d, task, ctx.force and not trained)
    path, report = st.outputs
    walls[st.name] = st.wall()
    try:
        policy = load_policy(path, task=task)
    except PolicyFileError as exc:
        sys.exit(f"main_job: error: {exc}")
    eval_dir = out / f"eval_{file_name}"
    st_c = Stage(
        out,
        f"evaluate_{file_name}",
        [st.hash, prof["eval_runs"], prof["eval_steps"], EVAL_VERSION],
        ctx.force,
        (eval_dir / "comparison.json",),
    )
    if not st_c.done():
        with st_c:
            history = json.loads(report.read_text())["history"]
            demo_set = Demos(read_bag(demos, task.num_regions), task)
            compare(
                expert,
                policy,
                task,
                eval_dir,
                demo_set,
                history,
                prof["eval_runs"],
                prof["eval_steps"],
                label=label,
            )
    walls[st_c.name] = st_c.wall()
    if not graph:
        return
    walls[f"graph_{file_name}"] = graph_stage(
        ctx, f"graph_{file_name}", path, KINDS[kind][1], st.hash
    )


def bag_vs_evaluate(
    policy, task, bag_path: Path, seed: int, runs: int = BAG_CHECK_RUNS
) -> dict[str, Any]:
    """The recorded run's time fractions against the per-run spread of ``evaluate`` for runs of
    the same length: a z-score per region; within sampling error when |z| <= 3."""
    from acrl_sim.bag import read_bag

    tr = read_bag(bag_path, task.num_regions)
    frac = tr.rewards.mean(0)
    summary, ro = evaluate(policy, task, runs, len(tr), seed=seed + 1)
    per_run = ro.time_fractions
    regions = {}
    for i, n in enumerate(task.region_names):
        mu, sd = float(per_run[:, i].mean()), float(per_run[:, i].std(ddof=1))
        regions[n] = {
            "bag": float(frac[i]),
            "evaluate_mean": mu,
            "evaluate_std": sd,
            "z": float((frac[i] - mu) / max(sd, 1e-9)),
        }
    return {
        "bag_steps": len(tr),
        "evaluate_runs": runs,
        "regions": regions,
        "within_sampling_error": all(abs(r["z"]) <= 3.0 for r in regions.values()),
    }


def graph_stage(ctx: StageContext, name: str, policy_path: Path, kind: str, upstream: str) -> float:
    """Run the live graph with ``policy_path`` recorded to ``bags/<name>``; summary JSON."""
    from gail_trainer.pipeline.run_graph import run_graph

    out, prof, task = ctx.out, ctx.prof, ctx.task
    graph_json = out / f"{name}.json"
    graph_bag = out / "bags" / name
    st = Stage(
        out,
        name,
        [upstream, prof["graph_steps"], ctx.seed, "graph-v2"],
        ctx.force,
        (graph_json, graph_bag / "metadata.yaml"),
    )
    if not st.done():
        with st:
            shutil.rmtree(graph_bag, ignore_errors=True)  # redoing the stage: a new recording
            graph_bag.parent.mkdir(parents=True, exist_ok=True)
            run = run_graph(
                policy_path,
                prof["graph_steps"],
                ctx.task_config,
                seed=ctx.seed,
                log_dir=out / "logs" / name,
                record_bag=graph_bag,
                expect_kind=kind,
                foxglove=ctx.foxglove,
                foxglove_public=ctx.foxglove_public,
            )
            policy = load_policy(policy_path, task=task)
            write_json(
                graph_json,
                {
                    **run.summary,
                    "policy": str(policy_path),
                    "bag": str(graph_bag),
                    "wall_s": round(run.wall_s, 2),
                    "steps_per_s": round(run.steps_per_s, 1),
                    "bag_vs_evaluate": bag_vs_evaluate(policy, task, graph_bag, ctx.seed),
                },
            )
    return st.wall()
