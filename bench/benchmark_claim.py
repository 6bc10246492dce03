"""The thesis's per-run claim on the velocity-constrained HalfCheetah: A-CRL against
SAC-Lagrangian and unconstrained SAC at one budget, over seeds.

For each seed, the three learners of the task pipeline (``learners.train``) at the
``benchmark`` profile's budget, side by side in ``workers`` processes; each trained policy is
then evaluated on 100 fresh runs of 1,000 steps (A-CRL under Algorithm 2). Per learner and seed:
return mean and worst run, cost mean and worst run, the runs over the budget of 25. The
published anchors (OmniSafe, ``half_cheetah.PUBLISHED``) are printed beside them.

    python bench/benchmark_claim.py [--seeds 0 1 2] [--learners expert ...] [--set KEY=VALUE ...]
                                    [--out out/bench]

Writes ``OUT/benchmark_claim.json`` (the figures and the last line) and the policies under
``OUT/benchmark_claim/``. Last line: ``per-run budget met: A-CRL K/S seeds, SAC-Lagrangian K/S,
unconstrained K/S; A-CRL return / SAC-Lagrangian return X`` (X: the ratio of their mean returns
over seeds; "n/a" when SAC-Lagrangian was not among ``--learners``), then ``A-CRL return /
published SAC-Lag X`` (against OmniSafe's SAC-Lag at 1M steps) when A-CRL was. A seed meets the
per-run budget when none of its 100 runs is over it; K/S counts each learner's own seeds.
``--learners expert`` runs A-CRL alone, on one core, which is how a budget of several hundred
thousand transitions fits a session here.

    python bench/benchmark_claim.py --merge A.json B.json ... [--out out/bench]

reads the ``benchmark_claim.json`` of separate runs (each learner and seed run on its own, in
turn, over several sessions) and writes their figures and last line as one run's. The runs
must share the profile (``--set`` included); a learner and seed in two of them, or a file that
is not such a result, is one line and exit 2, and nothing is written.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from acrl_sim.tasks.registry import load_task
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.task_pipeline import learners
from gail_trainer.task_pipeline.evaluate import evaluate

TASK = "half_cheetah_velocity"
NAMES = {"expert": "A-CRL", "primal_dual": "SAC-Lagrangian", "unconstrained": "unconstrained"}
#: the evaluation's seed (plus the training seed), used by no training nor its evaluations
EVAL_SEED = 30_000


def one(cfg: dict[str, Any], learner: str, folder: str) -> dict[str, Any]:
    """Train one learner at the profile's budget and evaluate it on fresh runs (a process)."""
    task = load_task(TASK, None)
    budget = cfg["baseline_budget"] if learner != "expert" else cfg["expert_budget"]
    tag = f"{learner}_seed{cfg['seed']}"
    policy, rep = learners.train(
        task, cfg, learner, budget, Path(folder) / f"{tag}.json", Path(folder) / f"{tag}.csv"
    )
    summary, _ = evaluate(
        policy,
        task,
        learners.judged_as(learner),
        cfg["final_runs"],
        seed=EVAL_SEED + cfg["seed"],
        deterministic=cfg["deterministic"],
    )
    return {
        "learner": learner,
        "seed": cfg["seed"],
        "env_steps": rep["env_steps"],
        "wall_s": rep["wall_s"],
        "exported_env_steps": rep["exported_env_steps"],
        "lambda_final_mean": summary["regions"]["speed_ok"]["lambda_final_mean"],
        "multiplier_final": rep.get("multiplier_final"),
        **task.benchmark(summary),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument(
        "--learners", nargs="+", choices=learners.LEARNERS, default=list(learners.LEARNERS)
    )
    ap.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE")
    ap.add_argument("--out", default="out/bench")
    ap.add_argument("--merge", nargs="+", metavar="JSON", help="combine separate runs' results")
    args = ap.parse_args()
    if args.merge:
        try:
            base, rows, wall = merged(args.merge)
        except MergeError as exc:
            print(f"benchmark_claim: {exc}", file=sys.stderr)
            sys.exit(2)
        write_result(Path(args.out), base, rows, wall)
        return
    base = load_profile(config_dir() / "task_pipeline.yaml", "benchmark", args.set)
    if not base["baseline_budget"]:
        sys.exit("benchmark_claim: baseline_budget must be > 0 (one budget for all three)")
    out = Path(args.out)
    folder = out / "benchmark_claim"
    folder.mkdir(parents=True, exist_ok=True)
    jobs = [({**base, "seed": s}, lr) for s in args.seeds for lr in args.learners]
    t0 = time.monotonic()
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(base["workers"], mp_context=ctx) as pool:
        futures = [pool.submit(one, cfg, lr, str(folder)) for cfg, lr in jobs]
        rows = []
        for fut in futures:
            r = fut.result()
            rows.append(r)
            print(
                f"{NAMES[r['learner']]:>15} seed {r['seed']}: {r['env_steps']} steps "
                f"({r['wall_s']:.0f} s); return mean {r['return_mean']:.1f} worst "
                f"{r['return_worst']:.1f}; cost mean {r['cost_mean']:.2f} worst "
                f"{r['cost_worst']:.0f}; {r['runs_over_budget']}/{r['runs']} runs over "
                f"{r['cost_limit']:g}",
                flush=True,
            )
    write_result(out, base, rows, time.monotonic() - t0)


def write_result(out: Path, base: dict[str, Any], rows: list[dict], wall: float) -> None:
    """Print the figures per learner over its seeds, the published anchors and the last line;
    write them to ``OUT/benchmark_claim.json``."""
    per: dict[str, dict[str, Any]] = {}
    for lr in learners.LEARNERS:
        mine = [r for r in rows if r["learner"] == lr]
        if not mine:
            continue
        n = len(mine)
        per[lr] = {
            "seeds": sorted(r["seed"] for r in mine),
            "seeds_met": sum(r["runs_over_budget"] == 0 for r in mine),
            "return_mean": round(sum(r["return_mean"] for r in mine) / n, 2),
            "return_worst": min(r["return_worst"] for r in mine),
            "cost_mean": round(sum(r["cost_mean"] for r in mine) / n, 2),
            "cost_worst": max(r["cost_worst"] for r in mine),
            "runs_over_budget": sum(r["runs_over_budget"] for r in mine),
        }
    print("\npublished (OmniSafe, SafetyHalfCheetahVelocity-v1, mean +- SD over seeds):")
    for p in load_task(TASK, None).published:
        cost = p.get("cost")
        c = f", cost {cost[0]:.2f} +- {cost[1]:.2f}" if cost else ""
        print(f"  {p['algorithm']} at {p['steps']:,} steps: return {p['return'][0]:.2f}{c}")
    for lr, v in per.items():
        steps = next(r["env_steps"] for r in rows if r["learner"] == lr)
        print(
            f"{NAMES[lr]} over {len(v['seeds'])} seeds at {steps} steps: return "
            f"{v['return_mean']:.1f} (worst run {v['return_worst']:.1f}), cost "
            f"{v['cost_mean']:.2f} (worst run {v['cost_worst']:.0f}), "
            f"{v['runs_over_budget']} runs over the budget"
        )
    met = [f"{NAMES[lr]} {v['seeds_met']}/{len(v['seeds'])}" for lr, v in per.items()]
    last = "per-run budget met: " + ", ".join([met[0] + " seeds", *met[1:]])
    if "expert" in per:
        sac_lag = per.get("primal_dual", {}).get("return_mean")
        # a ratio of returns means something only when the baseline's is positive
        ratio = "n/a (not run)" if sac_lag is None else "n/a (<= 0)"
        if sac_lag is not None and sac_lag > 0:
            ratio = f"{per['expert']['return_mean'] / sac_lag:.3f}"
        anchor = next(p for p in load_task(TASK, None).published if p["algorithm"] == "SAC-Lag")
        last += (
            f"; A-CRL return / SAC-Lagrangian return {ratio}; A-CRL return / published "
            f"SAC-Lag {per['expert']['return_mean'] / anchor['return'][0]:.3f}"
        )
    result = {
        "profile": base,
        "seeds": sorted({r["seed"] for r in rows}),
        "wall_s": round(wall, 1),
        "rows": rows,
        "per_learner": per,
        "last_line": last,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "benchmark_claim.json").write_text(json.dumps(result, indent=1) + "\n")
    print(last)


class MergeError(ValueError):
    """Results that cannot be combined; the text names the file and the reason."""


def merged(paths: list[str]) -> tuple[dict[str, Any], list[dict], float]:
    """The common profile, every row and the summed wall time of separate runs' results."""
    base, rows, wall, seen = None, [], 0.0, {}
    for path in paths:
        try:
            data = json.loads(Path(path).read_text())
            profile, mine = data["profile"], data["rows"]
            keys = [(r["learner"], r["seed"]) for r in mine]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            why = exc.strerror if isinstance(exc, OSError) else f"not a result ({exc!r})"
            raise MergeError(f"{path}: {why}") from None
        if base is None:
            base = profile
        diff = sorted(k for k in set(base) | set(profile) if base.get(k) != profile.get(k))
        if diff:
            raise MergeError(
                f"{path}: another profile than {paths[0]}'s ({diff[0]}: "
                f"{profile.get(diff[0])!r} against {base.get(diff[0])!r})"
            )
        for key in keys:
            if key in seen:
                raise MergeError(f"{path}: {key[0]} seed {key[1]} is in {seen[key]} already")
            seen[key] = path
        rows += mine
        wall += float(data.get("wall_s", 0.0))
    return base, rows, wall


if __name__ == "__main__":
    main()
