"""Does prefilling SAC's replay buffer from a bag reduce the online steps to the criterion?

Generates a demo bag with an existing expert (R runs x T steps, relabelled with fresh lambda
when loaded), then trains the ``default`` profile for each seed with and without it and prints
the online env steps and wall time at which the criterion was first met.

    python bench/expert_from_bags.py --policy out/quick/expert.json [--seeds 1 2 3]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from acrl_policy.policy_file import load_policy
from acrl_sim.world import load_task_config
from gail_trainer.expert.generate_demos import generate_demos
from gail_trainer.expert.train_expert import train_expert
from gail_trainer.pipeline.profiles import config_dir, load_profile


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="out/quick/expert.json")
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args()
    task = load_task_config(None)
    with tempfile.TemporaryDirectory() as d:
        demos = Path(d) / "demos"
        generate_demos(load_policy(args.policy, 2), task, demos, args.runs, args.steps, seed=7)
        for seed in args.seeds:
            cfg = load_profile(config_dir() / "expert.yaml", "default", [f"seed={seed}"])
            for label, bags in (("online only", None), ("bag prefill", [demos])):
                _, rep = train_expert(cfg, task, show_progress=False, bags=bags)
                r = rep["reached_criterion_at"]
                when = f"{r['env_steps']} online steps, {r['wall_s']:.1f} s" if r else "never"
                print(
                    f"seed {seed} {label:>11}: prefilled {rep['prefilled_transitions']}, "
                    f"criterion at {when}",
                    flush=True,
                )


if __name__ == "__main__":
    main()
