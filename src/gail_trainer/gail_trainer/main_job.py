"""The main job: train the A-CRL expert, evaluate it, run it in the live ROS 2 graph.

    ./run.sh [--profile quick|tiny|thesis] [--out out] [--seed 0] [--force]

Stages (each skipped when its output exists and was made with the same config hash):

1. ``expert``: train_expert with the profile's expert settings -> ``expert.json``
2. ``evaluate_expert``: 100 runs x 5,000 steps under Algorithm 2 -> ``eval_expert/`` (JSON,
   figures 5-7)
3. ``baseline``: the primal-dual baseline (SAC on s alone, lambda updated online while training)
   and its evaluation -> ``baseline.json``, ``eval_baseline/``
4. ``graph_expert``: sim_node + dual_updater_node + policy_node as processes over DDS with the
   expert file, recorded -> ``graph_expert.json`` (time fraction, final lambda, the offline
   check) and the bag ``bags/graph_expert``
5. ``demos``: expert demonstrations under Algorithm 2 -> the bag ``bags/demos``
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import PolicyFileError, load_policy
from acrl_sim.world import ConfigError, load_task_config
from gail_trainer import figures
from gail_trainer.evaluate import write_json, write_report
from gail_trainer.evaluation import evaluate
from gail_trainer.profiles import config_dir, content_hash, load_profile

#: Profiles of the main job: which expert profile, with which overrides, and the graph run.
PROFILES: dict[str, dict[str, Any]] = {
    "quick": {
        "expert": "default",
        "expert_set": [],
        "baseline_steps": 100_000,
        "graph_steps": 3000,
        "demo_runs": 200,
        "demo_steps": 1000,
        "eval_runs": 100,
        "eval_steps": 5000,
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
    },
}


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
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--profile", default="quick", choices=sorted(PROFILES))
    ap.add_argument("--out", default="out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--force", action="store_true", help="redo every stage")
    args = ap.parse_args(argv)
    prof = PROFILES[args.profile]
    out = Path(args.out) / args.profile
    out.mkdir(parents=True, exist_ok=True)
    try:
        task = load_task_config(args.task_config)
        expert_cfg = load_profile(
            config_dir() / "expert.yaml", prof["expert"], [*prof["expert_set"], f"seed={args.seed}"]
        )
    except ConfigError as exc:
        sys.exit(f"main_job: error: {exc}")
    t_start = time.monotonic()
    walls: dict[str, float] = {}

    # 1. expert -----------------------------------------------------------------------------
    from gail_trainer.train_expert import train_expert

    expert_path = out / "expert.json"
    st = Stage(out, "expert", [expert_cfg, task.to_dict()], args.force, (expert_path,))
    if not st.done():
        with st:
            _, report = train_expert(expert_cfg, task, expert_path, out / "expert.train.csv")
            reached = report["reached_criterion_at"]
            print(
                f"[expert] {report['env_steps']} env steps in {report['wall_s']:.1f} s; "
                + (
                    f"criterion met at {reached['env_steps']} steps"
                    if reached
                    else "criterion not met during training"
                )
            )
    walls["expert"] = st.wall()
    try:
        expert = load_policy(expert_path, task.num_regions)
    except PolicyFileError as exc:
        sys.exit(f"main_job: error: {exc}")

    # 2. evaluation ---------------------------------------------------------------------------
    eval_dir = out / "eval_expert"
    st = Stage(
        out,
        "evaluate_expert",
        [st.hash, prof["eval_runs"], prof["eval_steps"]],
        args.force,
        (eval_dir / "evaluation.json",),
    )
    if not st.done():
        with st:
            summary, ro = evaluate(expert, task, prof["eval_runs"], prof["eval_steps"], seed=0)
            write_report(expert, task, summary, ro, eval_dir, "A-CRL expert")
    walls["evaluate_expert"] = st.wall()
    expert_eval = json.loads((eval_dir / "evaluation.json").read_text())

    # 3. primal-dual baseline ---------------------------------------------------------------
    from gail_trainer.primal_dual import train_primal_dual

    base_path = out / "baseline.json"
    base_dir = out / "eval_baseline"
    st_b = Stage(
        out,
        "baseline",
        [expert_cfg, prof["baseline_steps"], prof["eval_runs"], prof["eval_steps"], task.to_dict()],
        args.force,
        (base_dir / "evaluation.json",),
    )
    if not st_b.done():
        with st_b:
            base, _ = train_primal_dual(
                expert_cfg, task, prof["baseline_steps"], base_path, out / "baseline.train.csv"
            )
            summary, ro = evaluate(
                base,
                task,
                prof["eval_runs"],
                prof["eval_steps"],
                seed=0,
                criterion=expert_eval["criterion"],
            )
            write_report(base, task, summary, ro, base_dir, "primal-dual baseline")
            trace = np.loadtxt(out / "baseline.train.csv", delimiter=",", skiprows=1, ndmin=2)
            figures.lambda_traces(trace, task, base_dir / "training_lambda.png")
    walls["baseline"] = st_b.wall()
    base_eval = json.loads((base_dir / "evaluation.json").read_text())
    figures.comparison_bars(
        {"A-CRL expert pi(s, lambda)": expert_eval, "primal-dual pi(s)": base_eval},
        task,
        out / "expert_vs_baseline.png",
        f"time fraction per region, {expert_eval['runs']} runs x {expert_eval['steps']} steps",
    )

    # 4. the live graph -------------------------------------------------------------------------
    from gail_trainer.run_graph import run_graph

    graph_json = out / "graph_expert.json"
    graph_bag = out / "bags" / "graph_expert"
    st = Stage(
        out,
        "graph_expert",
        [st.hash, prof["graph_steps"], args.seed],
        args.force,
        (graph_json, graph_bag / "metadata.yaml"),
    )
    if not st.done():
        with st:
            shutil.rmtree(graph_bag, ignore_errors=True)  # redoing the stage: a new recording
            graph_bag.parent.mkdir(parents=True, exist_ok=True)
            run = run_graph(
                expert_path,
                prof["graph_steps"],
                args.task_config,
                seed=args.seed,
                log_dir=out / "logs" / "graph_expert",
                record_bag=graph_bag,
            )
            write_json(
                graph_json,
                {
                    **run.summary,
                    "wall_s": round(run.wall_s, 2),
                    "steps_per_s": round(run.steps_per_s, 1),
                },
            )
    walls["graph_expert"] = st.wall()
    graph = json.loads(graph_json.read_text())

    # 5. expert demonstrations ---------------------------------------------------------------
    from acrl_sim.bag import read_bag
    from gail_trainer.generate_demos import generate_demos

    demos = out / "bags" / "demos"
    st_d = Stage(
        out,
        "demos",
        [st.hash, prof["demo_runs"], prof["demo_steps"], args.seed],
        args.force,
        (demos / "metadata.yaml",),
    )
    if not st_d.done():
        with st_d:
            shutil.rmtree(demos, ignore_errors=True)
            generate_demos(
                expert, task, demos, prof["demo_runs"], prof["demo_steps"], seed=args.seed
            )
    walls["demos"] = st_d.wall()
    demo_tr = read_bag(demos, task.num_regions)
    recorded = read_bag(graph_bag, task.num_regions)

    # summary -------------------------------------------------------------------------------
    print()
    print(f"acrl main job ({args.profile}), outputs in {out}/")
    for label, ev in (("A-CRL expert", expert_eval), ("primal-dual baseline", base_eval)):
        print(
            f"  {label}: {ev['runs']} runs x {ev['steps']} steps, criterion "
            f"{'met' if ev['meets_criterion'] else 'NOT met'}"
        )
        for name, r in ev["regions"].items():
            print(
                f"    {name:>6}: mean {r['mean']:.4f} worst {r['worst']:.4f} "
                f"final lambda {r['lambda_final_mean']:.2f}"
            )
    chk = graph["check"]
    print(
        f"  live graph, expert: {graph['steps']} lock-step steps at "
        f"{graph['steps_per_s']:.0f} steps/s; in order {chk['steps_in_order']}, "
        f"max lambda error {chk.get('max_lambda_error', float('nan')):.1e}"
    )
    for name, frac, lam in zip(
        graph["regions"], graph["time_fraction"], graph["lambda_final"], strict=True
    ):
        print(f"    {name:>6}: time fraction {frac:.3f}, final lambda {lam:.3f}")
    occ = ", ".join(
        f"{n} {v:.3f}" for n, v in zip(task.region_names, demo_tr.rewards.mean(0), strict=True)
    )
    print(
        f"  bags: {graph_bag} ({len(recorded)} steps recorded from the live graph), {demos} "
        f"({len(demo_tr)} demo transitions; time in regions {occ})"
    )
    print(
        "  wall time per stage: "
        + ", ".join(f"{k} {v:.1f} s" for k, v in walls.items())
        + f" (this run {time.monotonic() - t_start:.1f} s)"
    )
    print(f"  figures: {eval_dir}/*.png, {base_dir}/*.png, {out}/expert_vs_baseline.png")


if __name__ == "__main__":
    main()
