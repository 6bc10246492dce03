"""How the execution margin delta moves the A-CRL expert's runs against the HalfCheetah budget.

Under Algorithm 2 a run's fraction of steps within the speed limit ends at c + delta - lambda_T /
(eta T) unless lambda reaches 0: a converged expert sits at the budget, and about half of its
runs end a few steps over it. Delta is a parameter of execution only (the expert is trained on
random lambda, not on c), so the experts that ``bench/benchmark_claim.py`` trained are evaluated
again here, on the same 100 runs of each seed, at each margin: no training.

    python bench/benchmark_margin.py [--from out/bench] [--margins 0.005 0.01 0.015 0.02]

Per seed and margin: return mean and worst run, cost mean and worst run, runs over the budget.
Writes ``FROM/benchmark_margin.json``. Last line: ``per-run budget met by margin: 0.005 K/S,
... ; return at each margin / at the first: X, ...`` (the ratio of mean returns over seeds).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from benchmark_claim import EVAL_SEED, TASK  # noqa: E402

from acrl_policy.policy_file import PolicyFileError  # noqa: E402
from acrl_policy.task_policy import load_task_policy  # noqa: E402
from acrl_sim.tasks.registry import load_task  # noqa: E402
from gail_trainer.pipeline.profiles import config_dir, load_profile  # noqa: E402
from gail_trainer.task_pipeline.evaluate import evaluate  # noqa: E402
from gail_trainer.threads import set_threads  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--from", dest="src", default="out/bench", help="benchmark_claim's --out")
    ap.add_argument("--margins", type=float, nargs="+", default=[0.005, 0.01, 0.015, 0.02])
    args = ap.parse_args()
    cfg = load_profile(config_dir() / "task_pipeline.yaml", "benchmark", [])
    set_threads(cfg["torch_threads"])
    claim = Path(args.src) / "benchmark_claim.json"
    try:
        seeds = json.loads(claim.read_text())["seeds"]
    except (OSError, ValueError, KeyError) as exc:
        sys.exit(f"benchmark_margin: {claim}: {exc}; run bench/benchmark_claim.py first")
    rows = []
    t0 = time.monotonic()
    for margin in args.margins:
        if not 0 <= margin < 1:
            sys.exit(f"benchmark_margin: margin {margin}: expected 0 <= margin < 1")
        task = type(load_task(TASK, None)).from_config({"dual": {"margin": margin}})
        for seed in seeds:
            path = Path(args.src) / "benchmark_claim" / f"expert_seed{seed}.json"
            try:
                expert = load_task_policy(path, task)
            except PolicyFileError as exc:
                sys.exit(f"benchmark_margin: {exc}")
            summary, _ = evaluate(
                expert,
                task,
                "expert",
                cfg["final_runs"],
                seed=EVAL_SEED + seed,
                deterministic=cfg["deterministic"],
            )
            r = {"margin": margin, "seed": seed, **task.benchmark(summary)}
            rows.append(r)
            print(
                f"margin {margin:g} seed {seed}: return mean {r['return_mean']:.1f} worst "
                f"{r['return_worst']:.1f}; cost mean {r['cost_mean']:.2f} worst "
                f"{r['cost_worst']:.0f}; {r['runs_over_budget']}/{r['runs']} runs over "
                f"{r['cost_limit']:g} ({time.monotonic() - t0:.0f} s)",
                flush=True,
            )
    by = {m: [r for r in rows if r["margin"] == m] for m in args.margins}
    met = {m: sum(r["runs_over_budget"] == 0 for r in rs) for m, rs in by.items()}
    ret = {m: sum(r["return_mean"] for r in rs) / len(rs) for m, rs in by.items()}
    first = ret[args.margins[0]]
    line = (
        "per-run budget met by margin: "
        + ", ".join(f"{m:g} {met[m]}/{len(seeds)}" for m in args.margins)
        + "; return at each margin / at the first: "
        + ", ".join(f"{ret[m] / first:.3f}" for m in args.margins)
    )
    out = Path(args.src) / "benchmark_margin.json"
    out.write_text(json.dumps({"rows": rows, "summary": line}, indent=1) + "\n")
    print(line)


if __name__ == "__main__":
    main()
