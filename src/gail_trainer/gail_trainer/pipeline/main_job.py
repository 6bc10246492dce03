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
import sys
import time
from pathlib import Path
from typing import Any

from acrl_policy.policy_file import PolicyFileError, load_policy
from acrl_sim.world import ConfigError, load_task_config
from gail_trainer.pipeline.profiles import config_dir, content_hash, load_profile
from gail_trainer.pipeline.stages import (
    Alongside,
    DemoSet,
    StageContext,
    baseline_stage,
    bound_stage,
    demos_stage,
    distilled_stages,
    evaluate_expert_stage,
    expert_stage,
    gail_message,
    graph_stage,
    recurrent_message,
    train_stage,
)
from gail_trainer.report import figures
from gail_trainer.report.evaluate import write_json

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
    ctx = StageContext(
        out,
        task,
        prof,
        args.seed,
        args.force,
        args.task_config,
        args.foxglove,
        args.foxglove_public,
    )
    walls = ctx.walls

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
    rec_train = (out, "recurrent", ("recurrent", "recurrent"), rec_cfg, recurrent_message)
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
        walls["graph_expert"] = graph_stage(ctx, "graph_expert", expert_path, "expert", st.hash)

        # 6-8. GAIL into pi(s), evaluated and swapped in; 9. the memoryless bound
        demo = DemoSet(demos, st_d, expert)  # what both kinds' stages read
        names = ("gail", "distilled")
        distilled_stages(ctx, "memoryless", names, gail_cfg, "GAIL distilled", gail_message, demo)
        walls["bound"] = bound_stage(out, st_d, demos, prof, task, args.force).wall()
        if alongside is not None:
            alongside.join()
    finally:
        if alongside is not None:
            alongside.stop()

    # 10-12. the recurrent policy (trained alongside), evaluated and swapped in
    distilled_stages(
        ctx,
        "recurrent",
        rec_train[2],
        rec_cfg,
        "recurrent distilled",
        recurrent_message,
        demo,
        trained=alongside is not None,
    )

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


if __name__ == "__main__":
    main()
