"""Distillation speed: env steps and wall time to the distilled criterion, default vs plain GAIL.

    python bench/distill_speed.py --expert out/quick/expert.json --demos out/quick/bags/demos \\
        [--budget 600000] [--seeds 0 1 2] [--plain-budget 300000]

For each seed the ``default`` profile trains for ``--budget`` learner env steps; the ``plain``
profile (no warm start, thesis-like settings) trains once at ``--plain-budget`` in the same run.
Each run prints when its periodic evaluation first met the criterion (mean >= 0.40 and worst
run >= 0.35 in every region, 100 runs x 5,000 steps), the exported policy's final evaluation
(seed 0, the main job's protocol) with its occupancy JS to the expert against the expert's
split-half JS, and the learner's throughput. Nothing is hard-coded: every figure is measured.
"""

from __future__ import annotations

import argparse
import json
import time

import torch

from acrl_policy.policy_file import load_policy
from acrl_sim.world import load_task_config
from gail_trainer.distill.demos import load_demos
from gail_trainer.distill.gail import train_gail
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.report.evaluation import distilled_criterion, evaluate, occupancy_js, rollout


def run(profile: str, overrides: list[str], task, demos, expert_states, split_half) -> dict:
    cfg = load_profile(config_dir() / "gail.yaml", profile, overrides)
    t0 = time.monotonic()
    policy, rep = train_gail(cfg, task, demos, progress=False)
    wall = time.monotonic() - t0
    summary, ro = evaluate(policy, task, 100, 5000, seed=0, criterion=distilled_criterion(task))
    js = occupancy_js(ro.states, expert_states, task.size)
    return {
        "profile": profile,
        "overrides": overrides,
        "env_steps": rep["env_steps"],
        "wall_s": round(wall, 1),
        "steps_per_s": round(rep["env_steps"] / wall),
        "reached_criterion_at": rep["reached_criterion_at"],
        "exported_at_env_steps": (rep["selected"] or {"env_steps": rep["env_steps"]})["env_steps"],
        "final": {
            n: (round(r["mean"], 4), round(r["worst"], 4)) for n, r in summary["regions"].items()
        },
        "meets_time_criterion": summary["meets_criterion"],
        "occupancy_js": round(js, 5),
        "js_limit": round(2 * split_half, 5),
        "meets_js": js <= 2 * split_half,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--expert", required=True)
    ap.add_argument("--demos", nargs="+", required=True)
    ap.add_argument("--budget", type=int, default=600_000)
    ap.add_argument("--plain-budget", type=int, default=300_000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    torch.set_num_threads(1)
    task = load_task_config(None)
    expert = load_policy(args.expert, task.num_regions)
    demos = load_demos(args.demos, task)
    ex_a = rollout(expert, task, 100, 5000, seed=0)
    ex_b = rollout(expert, task, 100, 5000, seed=1)
    split_half = occupancy_js(ex_a.states, ex_b.states, task.size)
    ev, _ = evaluate(expert, task, 100, 5000, seed=0)
    print(
        "expert (100 x 5000): "
        + ", ".join(f"{n} {r['mean']:.4f}/{r['worst']:.4f}" for n, r in ev["regions"].items())
        + f" (mean/worst); split-half occupancy JS {split_half:.5f} bits"
    )
    results = []
    for seed in args.seeds:
        results.append(
            run(
                "default",
                [f"seed={seed}", f"total_steps={args.budget}"],
                task,
                demos,
                ex_a.states,
                split_half,
            )
        )
        print(json.dumps(results[-1]), flush=True)
    results.append(
        run(
            "plain",
            ["seed=0", f"total_steps={args.plain_budget}"],
            task,
            demos,
            ex_a.states,
            split_half,
        )
    )
    print(json.dumps(results[-1]), flush=True)
    d = [r for r in results if r["profile"] == "default"]
    p = results[-1]
    met = sum(r["meets_time_criterion"] and r["meets_js"] for r in d)
    print(
        f"default: criterion (time + JS) met by {met}/{len(d)} seeds; reached during training "
        f"by {sum(r['reached_criterion_at'] is not None for r in d)}/{len(d)}; throughput "
        f"{sum(r['steps_per_s'] for r in d) / len(d):.0f} steps/s vs plain {p['steps_per_s']} "
        f"(ratio {sum(r['steps_per_s'] for r in d) / len(d) / p['steps_per_s']:.1f}x)"
    )
    print(
        f"plain GAIL at {p['env_steps']} steps: final {p['final']}, JS {p['occupancy_js']}, "
        f"reached {p['reached_criterion_at']}"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"expert": ev, "split_half_js": split_half, "runs": results}, f, indent=2)


if __name__ == "__main__":
    main()
