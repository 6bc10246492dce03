"""Expert training speed: the default profile to the criterion vs the thesis recipe's rate.

For each seed: train the ``default`` profile (evaluating as it trains, stopping at the
criterion), then evaluate the exported policy afresh (100 runs x 5,000 steps, a seed never used
in training). Then run the ``thesis`` profile (SB3 SAC defaults, one environment) for a short
while in the same process and extrapolate its rate to 1M steps.

    python bench/expert_speed.py [--seeds 0 1 2] [--thesis-steps 3000]
Goal: criterion in <= 60 s of training (>= 200x faster than the thesis recipe).
"""

from __future__ import annotations

import argparse
import time

from acrl_sim.world import load_task_config
from gail_trainer.expert.train_expert import train_expert
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.report.evaluation import evaluate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--thesis-steps", type=int, default=3000)
    args = ap.parse_args()
    task = load_task_config(None)
    cfg_file = config_dir() / "expert.yaml"
    rows = []
    for seed in args.seeds:
        cfg = load_profile(cfg_file, "default", [f"seed={seed}"])
        policy, rep = train_expert(cfg, task, show_progress=False)
        reached = rep["reached_criterion_at"]
        fresh, _ = evaluate(policy, task, 100, 5000, seed=12345 + seed)
        rows.append((seed, rep, reached, fresh))
        regs = fresh["regions"]
        when = f"{reached['env_steps']} steps, {reached['wall_s']} s" if reached else "never"
        figs = ", ".join(
            f"{n} mean {r['mean']:.4f} worst {r['worst']:.4f}" for n, r in regs.items()
        )
        verdict = "MET" if fresh["meets_criterion"] else "not met"
        print(
            f"seed {seed}: trained {rep['env_steps']} steps in {rep['wall_s']:.1f} s; criterion "
            f"during training at {when}; fresh eval {figs} -> {verdict}",
            flush=True,
        )
    thesis = load_profile(
        cfg_file,
        "thesis",
        [
            f"total_steps={args.thesis_steps}",
            f"eval_every={10 * args.thesis_steps}",
            "learning_starts=100",
        ],
    )
    t0 = time.monotonic()
    _, trep = train_expert(thesis, task, show_progress=False)
    t_rate = trep["env_steps"] / (time.monotonic() - t0)
    t_1m = 1_000_000 / t_rate
    print(f"thesis recipe: {t_rate:.1f} env steps/s -> 1M steps in {t_1m / 3600:.2f} h")
    times = [r[2]["wall_s"] for r in rows if r[2]]
    met = sum(r[3]["meets_criterion"] for r in rows)
    if times:
        worst = max(times)
        print(
            f"default profile: criterion reached in {', '.join(f'{t:.1f}' for t in times)} s "
            f"(worst {worst:.1f} s); fresh evaluation met the criterion for {met}/{len(rows)} "
            f"seeds; speed-up vs thesis 1M steps: {t_1m / worst:.0f}x (goal >= 200x, <= 60 s)"
        )
    else:
        print("default profile: criterion never reached")


if __name__ == "__main__":
    main()
