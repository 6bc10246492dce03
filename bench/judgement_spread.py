"""How often a memoryless pi(s) passes one judgement of its criterion, over fresh seeds.

    python bench/judgement_spread.py [--policy out/quick/distilled.json ...] [--no-table]
        [--demos out/quick/bags/demos] [--judgements 40] [--seed 50000]

The memoryless criterion (mean >= c_i over 100 runs x 5,000 steps; imitation JS to the demos
<= 2 x their split-half) is one noisy judgement: a memoryless chain stays in a region for
hundreds of steps, so a 100-run mean moves by a few hundredths between seeds, and the JS by a
fifth of its limit. This judges each ``--policy`` ``--judgements`` times exactly as training's
evaluations do (``evaluation_row``: the fractions of 100 x 5,000 runs, the imitation JS of
1,000 runs against 1,000 demo runs), judgement k on seed ``--seed`` + 10 k for every policy
(paired), and reports how many it passed and the spread of its selection margin. The tabular
imitator counted from the same demos (the memoryless bound) is judged first, unless
``--no-table``. A bench that judges K seeds' exports once each meets K/K with the product of
their pass rates, which the last line gives.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from acrl_policy.policy_file import PolicyFileError, load_policy
from acrl_sim.world import load_task_config
from gail_trainer.distill.demos import Demos, evaluation_row, load_demos
from gail_trainer.distill.tabular import tabular_imitator
from gail_trainer.threads import set_threads


def spread(policy, task, demos: Demos, judgements: int, seed: int) -> dict:
    """Pass count and the mean and SD of each figure over ``judgements`` fresh judgements."""
    rows = [
        evaluation_row(policy, task, demos, 100, 5000, 1000, seed + 10 * k)
        for k in range(judgements)
    ]
    keys = [f"{n}_mean" for n in task.region_names] + ["js_to_demos", "margin"]
    stats = {k: np.array([r[k] for r in rows], dtype=float) for k in keys}
    return {
        "met": sum(bool(r["meets_criterion"]) for r in rows),
        "limit": 2 * float(np.mean([r["demo_split_half_js"] for r in rows])),
        **{k: (v.mean(), v.std(ddof=1) if len(v) > 1 else 0.0) for k, v in stats.items()},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", nargs="*", default=[], help="lambda-free pi(s) policy files")
    ap.add_argument("--demos", nargs="+", default=["out/quick/bags/demos"])
    ap.add_argument("--no-table", action="store_true", help="skip the tabular imitator")
    ap.add_argument("--judgements", type=int, default=40)
    ap.add_argument("--seed", type=int, default=50_000)
    args = ap.parse_args()
    if args.judgements < 1:
        sys.exit("judgement_spread: --judgements must be at least 1")
    if args.no_table and not args.policy:
        sys.exit("judgement_spread: nothing to judge (no --policy and --no-table)")
    for p in args.demos:
        if not Path(p).exists():
            sys.exit(f"judgement_spread: {p} does not exist (run ./run.sh first, or pass --demos)")
    set_threads(1)
    task = load_task_config(None)
    try:
        students = [(p, load_policy(p, task=task)) for p in args.policy]
    except (OSError, PolicyFileError) as e:
        sys.exit(f"judgement_spread: {e}")
    if bad := [p for p, pol in students if pol.is_expert or pol.is_recurrent]:
        sys.exit(f"judgement_spread: not a memoryless pi(s): {', '.join(bad)}")
    tr = load_demos(args.demos, task)
    demos = Demos(tr, task)
    if not args.no_table:
        students.insert(
            0, ("tabular imitator", tabular_imitator(demos.states, demos.actions, task))
        )
    print(
        f"{args.judgements} judgements each (seeds {args.seed} + 10 k), demos {demos.runs} runs "
        f"x {demos.steps_per_run}"
    )
    rates = []
    for label, policy in students:
        t0 = time.monotonic()
        s = spread(policy, task, demos, args.judgements, args.seed)
        figures = "  ".join(
            f"{n} {s[f'{n}_mean'][0]:.3f} ± {s[f'{n}_mean'][1]:.3f}" for n in task.region_names
        )
        print(
            f"  {label}: met {s['met']}/{args.judgements}  {figures}  imitation JS "
            f"{s['js_to_demos'][0]:.5f} ± {s['js_to_demos'][1]:.5f} (limit {s['limit']:.5f})  "
            f"margin {s['margin'][0]:+.4f} ± {s['margin'][1]:.4f}  ({time.monotonic() - t0:.0f} s)"
        )
        rates.append((label, s["met"] / args.judgements))
    learned = [r for label, r in rates if label != "tabular imitator"]
    print(
        "pass rate of one judgement: "
        + ", ".join(f"{label} {r:.2f}" for label, r in rates)
        + (
            f"; all {len(learned)} policies pass one judgement each with p = {np.prod(learned):.2f}"
            if learned
            else ""
        )
    )


if __name__ == "__main__":
    main()
