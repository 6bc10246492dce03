"""The main job: expert -> demos -> (recurrent BC alongside) expert evaluation, baseline, live
graph -> GAIL, evaluated and swapped in -> bound -> recurrent evaluated and swapped in -> report.

    ./run.sh [--profile quick|tiny|thesis-scale|thesis] [--out out] [--seed 0] [--force]
             [--foxglove [HOST:PORT]] [--foxglove-public] [--eta auto|yes|no|only]

Stages, in the order they run (each skipped when its output exists and was made with the same
config hash):

1. ``expert``: train_expert with the profile's expert settings -> ``expert.json``
2. ``demos``: expert demonstrations under Algorithm 2 -> the bag ``bags/demos``. The
   ``recurrent`` training (sequence BC of the recurrent pi over the pose history) needs only
   these, so it starts now in a child process of its own (one core each; log
   ``recurrent.log``) and runs alongside stages 3-9; the job waits for it after 9
3. ``evaluate_expert``: 100 runs x 5,000 steps under Algorithm 2 -> ``eval_expert/`` (JSON,
   figures 5-7)
4. ``baseline``: the primal-dual baseline (SAC on s alone, lambda updated online while training)
   and its evaluation -> ``baseline.json``, ``eval_baseline/``
5. ``graph_expert``: sim_node + dual_updater_node + policy_node as processes over DDS with the
   expert file, recorded -> ``graph_expert.json`` (time fraction, final lambda, the offline
   check) and the bag ``bags/graph_expert``
6. ``gail``: train_gail from the demos -> ``distilled.json`` (+ training log and report)
7. ``evaluate_distilled``: the distilled policy's criterion, occupancy JS to the expert and
   figures 8-11 -> ``eval_distilled/``
8. ``graph_distilled``: the same live graph with the distilled file (dual updater for
   monitoring), recorded -> ``graph_distilled.json``, ``bags/graph_distilled``
9. ``bound``: the tabular occupancy imitator counted from the demos, evaluated: the memoryless
   bound on the worst run -> ``eval_tabular/``
10. ``recurrent`` (trained alongside) -> ``recurrent.json`` (+ training log and report)
11. ``evaluate_recurrent``: its criterion (the expert's own), imitation JS, JS to the expert, the
    memory probe and figures -> ``eval_recurrent/``
12. ``graph_recurrent``: the same live graph with the recurrent file, recorded ->
    ``graph_recurrent.json``, ``bags/graph_recurrent``
13. ``report``: ``summary.json`` and ``report.md`` from the stages' JSON files

Training curves: TensorBoard event files under ``tb/<stage>`` (``tensorboard --logdir
out/quick/tb``): SB3's own scalars, the discriminator's loss and accuracy, and every row of
the training logs as ``eval/<column>``.

Outputs are written under temporary names and renamed; a stage's marker is written last.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import PolicyFileError, load_policy
from acrl_sim.world import ConfigError, load_task_config
from gail_trainer.pipeline.profiles import config_dir, content_hash, load_profile
from gail_trainer.report import figures
from gail_trainer.report.evaluate import write_json, write_report
from gail_trainer.report.evaluation import BAG_CHECK_RUNS, distilled_criterion, evaluate

#: The evaluation.json layout: a stage made with another version is redone (v2: per-run
#: fractions and criteria from the task).
EVAL_VERSION = "eval-v2"

#: Profiles of the main job: which expert profile, with which overrides, and the graph run.
PROFILES: dict[str, dict[str, Any]] = {
    "quick": {
        "expert": "default",
        "expert_set": [],
        "baseline_steps": 100_000,
        "graph_steps": 3000,
        "demo_runs": 2000,  # as many as the recurrent fit needs (2M transitions in about 8 s)
        "demo_steps": 1000,
        "eval_runs": 100,
        "eval_steps": 5000,
        "gail": "default",
        # 3 passes over 2,000 runs: the BC budget of 30 over 200. Both distillers train to their
        # criterion, confirmed on fresh seeds, within a budget (a task they were not tuned on
        # may need more than the thesis task's 114,688 GAIL steps and 16 recurrent epochs)
        "gail_set": ["bc_epochs=3", "stop_on_criterion=true", "total_steps=1800000"],
        "recurrent": "default",
        "recurrent_set": ["stop_on_criterion=true", "epochs=64"],
    },
    "tiny": {
        "expert": "default",
        "expert_set": ["total_steps=30000", "eval_every=10000", "eval_runs=20", "eval_steps=1000"],
        "baseline_steps": 10_000,
        "graph_steps": 500,
        "demo_runs": 20,
        "demo_steps": 200,
        "eval_runs": 20,
        "eval_steps": 1000,
        "gail": "default",
        "gail_set": [
            "total_steps=16384",
            "n_steps=64",
            "bc_epochs=3",
            "eval_every=8192",
            "eval_runs=20",
            "eval_steps=1000",
            "js_runs=10",
            "episode_steps=200",
            "disc_batch_size=1024",  # a smoke test: smaller discriminator steps than quick's
            "disc_updates=16",
        ],
        "recurrent": "default",
        "recurrent_set": ["epochs=2", "eval_every_epochs=1", "eval_runs=20", "eval_steps=1000"],
    },
    # The thesis's budgets (1M expert and baseline steps, 10,000 x 1,000 demonstrations, 15M
    # distillation steps) on the project's batched trainers. The expert trains its whole budget
    # (no stop at the criterion), evaluated every 25,000 steps, so that its curve shows what the
    # budget buys beyond the criterion.
    "thesis-scale": {
        "expert": "default",
        "expert_set": ["total_steps=1000000", "stop_on_criterion=false"],
        "baseline_steps": 1_000_000,
        "graph_steps": 5000,
        "demo_runs": 10_000,
        "demo_steps": 1000,
        "eval_runs": 100,
        "eval_steps": 5000,
        "gail": "default",
        # one BC pass over the 10M demo transitions; an evaluation every 500k steps
        "gail_set": ["total_steps=15000000", "bc_epochs=1", "eval_every=500000"],
        "recurrent": "default",
        # 4 passes over 10,000 runs: 40M sequence steps through the GRU (the memoryless budget
        # is 15M learner steps) and 1,250 updates (the quick profile's 16 x 2,000 runs: 1,000)
        "recurrent_set": ["epochs=4", "eval_every_epochs=1"],
    },
    "thesis": {
        "expert": "thesis",
        "expert_set": [],
        "baseline_steps": 1_000_000,
        "graph_steps": 5000,
        "demo_runs": 10_000,
        "demo_steps": 1000,
        "eval_runs": 100,
        "eval_steps": 5000,
        "gail": "thesis",
        "gail_set": [],
        "recurrent": "default",
        "recurrent_set": [],
    },
}


def trainer_configs(
    prof: dict[str, Any],
    seed: int,
    expert_set: list[str] = (),
    gail_set: list[str] = (),
    recurrent_set: list[str] = (),
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The expert, GAIL and recurrent settings of a job profile, with ``seed`` and the
    overrides (``key=value``) on top; :class:`ConfigError` names a bad one."""
    return (
        load_profile(
            config_dir() / "expert.yaml",
            prof["expert"],
            [*prof["expert_set"], f"seed={seed}", *expert_set],
        ),
        load_profile(
            config_dir() / "gail.yaml", prof["gail"], [*prof["gail_set"], f"seed={seed}", *gail_set]
        ),
        load_profile(
            config_dir() / "recurrent.yaml",
            prof["recurrent"],
            [*prof["recurrent_set"], f"seed={seed}", *recurrent_set],
        ),
    )


def fresh_dir(path: Path) -> Path:
    """``path`` emptied: a stage that is redone logs TensorBoard curves of its own run only."""
    shutil.rmtree(path, ignore_errors=True)
    return path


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


def main(argv: list[str] | None = None) -> None:
    args = sys.argv[1:] if argv is None else argv
    if any(a == "--task" or a.startswith("--task=") for a in args):
        # a task of the API (acrl_sim.tasks): the task pipeline, with its own profiles
        from gail_trainer.task_pipeline.job import main as task_main

        task_main(args)
        return
    try:
        run_main(argv)
    except KeyboardInterrupt:
        print("main_job: interrupted; finished stages are kept, rerun to resume", file=sys.stderr)
        sys.exit(130)


def run_main(argv: list[str] | None = None) -> None:
    from gail_trainer.pipeline.run_graph import add_foxglove_argument

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="quick", choices=sorted(PROFILES))
    ap.add_argument("--out", default="out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--force", action="store_true", help="redo every stage")
    add_foxglove_argument(ap, "serve each live-graph stage to the Foxglove app")
    ap.add_argument(
        "--gail-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a GAIL setting of the profile (train_gail --set)",
    )
    ap.add_argument(
        "--recurrent-profile",
        default=None,
        metavar="NAME",
        help="the recurrent-BC profile (config/recurrent.yaml) instead of the job profile's",
    )
    ap.add_argument(
        "--recurrent-set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a recurrent-BC setting (train_distilled --kind recurrent --set)",
    )
    ap.add_argument(
        "--eta",
        choices=("auto", "yes", "no", "only"),
        default="auto",
        help="estimate every stage's time from short probes first (auto: for the thesis "
        "profile); only: print the estimate and exit",
    )
    args = ap.parse_args(argv)
    prof = PROFILES[args.profile]
    if args.recurrent_profile:
        prof = {**prof, "recurrent": args.recurrent_profile}
    out = Path(args.out) / args.profile
    out.mkdir(parents=True, exist_ok=True)
    try:
        task = load_task_config(args.task_config)
        expert_cfg, gail_cfg, rec_cfg = trainer_configs(
            prof, args.seed, gail_set=args.gail_set, recurrent_set=args.recurrent_set
        )
    except ConfigError as exc:
        sys.exit(f"main_job: error: {exc}")
    from gail_trainer.pipeline import eta

    cfgs = (prof, expert_cfg, gail_cfg, rec_cfg)
    plan_hash = content_hash(*cfgs, task.to_dict())
    if args.eta in ("yes", "only") or (args.eta == "auto" and args.profile == "thesis"):
        t0 = time.monotonic()
        cost = eta.measure(*cfgs, task, args.task_config)
        estimates = eta.plan(*cfgs, cost)
        probe_s = time.monotonic() - t0
        print(eta.format_plan(args.profile, estimates, probe_s), flush=True)
        write_json(out / "eta.json", eta.to_json(estimates, cost, probe_s, plan_hash))
        if args.eta == "only":
            return
    t_start = time.monotonic()
    walls: dict[str, float] = {}

    # 1. the expert ------------------------------------------------------------------------------
    st = expert_stage(out, expert_cfg, task, args.force)
    walls["expert"] = st.wall()
    expert_path = out / "expert.json"
    try:
        expert = load_policy(expert_path, task=task)
    except PolicyFileError as exc:
        sys.exit(f"main_job: error: {exc}")

    # 2. expert demonstrations: all the recurrent training needs, so it starts right after them,
    # in a child process on the other core, and runs alongside stages 3-9 -----------------------
    st_d = demos_stage(out, st, expert, prof, args.seed, task, args.force)
    walls["demos"] = st_d.wall()
    demos = out / "bags" / "demos"
    from gail_trainer.pipeline import main_job  # picklable by its name, also as __main__

    rec_train = (out, "recurrent", ("recurrent", "recurrent"), rec_cfg, main_job.recurrent_message)
    alongside = None
    st_r = train_stage(*rec_train, demos, st_d, task, args.force, run=False)
    if not st_r.done():
        alongside = Alongside(st_r, out / "recurrent.log", (*rec_train, demos, st_d, task))
    try:
        # 3-5. the expert's evaluation, the primal-dual baseline, the live graph with the expert
        st_ev = evaluate_expert_stage(out, st, expert, prof, task, args.force)
        walls["evaluate_expert"] = st_ev.wall()
        eval_dir = out / "eval_expert"
        expert_eval = json.loads((eval_dir / "evaluation.json").read_text())
        st_b = baseline_stage(out, expert_cfg, prof, task, args.force, expert_eval["criterion"])
        walls["baseline"] = st_b.wall()
        base_eval = json.loads((out / "eval_baseline" / "evaluation.json").read_text())
        figures.comparison_bars(
            {"A-CRL expert pi(s, lambda)": expert_eval, "primal-dual pi(s)": base_eval},
            task,
            out / "expert_vs_baseline.png",
            f"time fraction per region, {expert_eval['runs']} runs x {expert_eval['steps']} steps",
        )
        walls["graph_expert"] = graph_stage(
            out, "graph_expert", expert_path, "expert", st.hash, prof, args, task
        )

        # 6-8. GAIL into pi(s), evaluated and swapped in; 9. the memoryless bound
        shared = (demos, st_d, expert, prof, args, task, walls)  # what both kinds' stages read
        gail_labels = ("GAIL distilled", gail_message)
        distilled_stages(out, "memoryless", ("gail", "distilled"), gail_cfg, *gail_labels, *shared)
        walls["bound"] = bound_stage(out, st_d, demos, prof, task, args.force).wall()
        if alongside is not None:
            alongside.join()
    finally:
        if alongside is not None:
            alongside.stop()

    # 10-12. the recurrent policy (trained alongside), evaluated and swapped in
    rec_labels = ("recurrent distilled", recurrent_message)
    distilled_stages(*rec_train[:4], *rec_labels, *shared, trained=alongside is not None)

    # 13. report --------------------------------------------------------------------------------
    from gail_trainer.report.summary import build_summary, print_summary, write_markdown

    evals = {}  # every policy's evaluation summary, for the per-run figure
    for label, rel in [
        ("A-CRL expert", "eval_expert/evaluation.json"),
        ("primal-dual", "eval_baseline/evaluation.json"),
        ("GAIL pi(s)", "eval_distilled/comparison.json"),
        ("recurrent", "eval_recurrent/comparison.json"),
        ("tabular bound", "eval_tabular/evaluation.json"),
    ]:
        data = json.loads((out / rel).read_text())
        evals[label] = data.get("distilled", data)  # a comparison holds the evaluation
    figures.per_run_fractions(
        evals,
        task,
        out / "per_run_fractions.png",
        f"time fraction of each of {prof['eval_runs']} runs x {prof['eval_steps']} steps",
    )

    expert_training = json.loads(expert_path.read_text())["training"]
    figures.expert_curve(
        expert_training["evaluations"],
        task,
        eval_dir / "training_curve.png",
        expert_training.get("exported_env_steps"),
    )
    plan_file = out / "eta.json"
    plan = json.loads(plan_file.read_text()) if plan_file.exists() else {}
    summary = build_summary(
        out,
        args.profile,
        list(walls),
        eta.stage_budgets(*cfgs),
        plan if plan.get("config_hash") == plan_hash else None,
    )
    write_markdown(out, summary)
    print_summary(summary, out)
    print(f"  (this invocation {time.monotonic() - t_start:.1f} s)")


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
        from gail_trainer.pipeline import main_job  # by its name, also when run as __main__

        ctx = multiprocessing.get_context("spawn")  # no fork of a process that holds threads
        self.proc = ctx.Process(
            target=main_job._train_in_child, args=(log, stage_args), daemon=True
        )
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
    out,
    kind,
    names,
    cfg,
    label,
    message,
    demos,
    st_d,
    expert,
    prof,
    args,
    task,
    walls,
    graph=True,
    trained=False,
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

    file_name = names[1]
    st = train_stage(out, kind, names, cfg, message, demos, st_d, task, args.force and not trained)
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
        args.force,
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
        out, f"graph_{file_name}", path, KINDS[kind][1], st.hash, prof, args, task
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


def graph_stage(
    out: Path, name: str, policy_path: Path, kind: str, upstream: str, prof, args, task
) -> float:
    """Run the live graph with ``policy_path`` recorded to ``bags/<name>``; summary JSON."""
    from gail_trainer.pipeline.run_graph import run_graph

    graph_json = out / f"{name}.json"
    graph_bag = out / "bags" / name
    st = Stage(
        out,
        name,
        [upstream, prof["graph_steps"], args.seed, "graph-v2"],
        args.force,
        (graph_json, graph_bag / "metadata.yaml"),
    )
    if not st.done():
        with st:
            shutil.rmtree(graph_bag, ignore_errors=True)  # redoing the stage: a new recording
            graph_bag.parent.mkdir(parents=True, exist_ok=True)
            run = run_graph(
                policy_path,
                prof["graph_steps"],
                args.task_config,
                seed=args.seed,
                log_dir=out / "logs" / name,
                record_bag=graph_bag,
                expect_kind=kind,
                foxglove=args.foxglove,
                foxglove_public=args.foxglove_public,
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
                    "bag_vs_evaluate": bag_vs_evaluate(policy, task, graph_bag, args.seed),
                },
            )
    return st.wall()


if __name__ == "__main__":
    main()
