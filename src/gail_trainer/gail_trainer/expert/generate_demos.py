"""generate_demos: expert demonstrations under Algorithm 2, written as a bag in the recorder's
schema (a trainer cannot tell it from a recorded run).

Runs are rolled out in batches with :func:`gail_trainer.report.evaluation.rollout` (the same
dynamics
as the live graph), encoded with :class:`acrl_sim.bag.StepEncoder` (numpy, no per-message
objects) and written run after run. The bag is written under a temporary name and renamed
when complete, so an interrupted run never leaves a bag that looks finished.

    generate_demos --policy out/quick/expert.json --runs 10000 --steps 1000 --out out/demos
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from acrl_policy.policy_file import Policy, PolicyFileError, load_policy
from acrl_sim import bag
from acrl_sim.interfaces import provenance
from acrl_sim.world import ConfigError, TaskConfig, World, load_task_config
from gail_trainer.report.evaluation import rollout


def generate_demos(
    policy: Policy,
    task: TaskConfig,
    out: str | Path,
    runs: int,
    steps: int,
    seed: int = 0,
    deterministic: bool = False,
    storage: str = "mcap",
    batch_runs: int = 500,
    starts: np.ndarray | None = None,
) -> dict:
    """Write ``runs`` x ``steps`` expert transitions to the bag folder ``out``."""
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out}: exists already; generate_demos never overwrites")
    staging = out.with_name(f".{out.name}.partial")  # bag folder and file keep their names
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    tmp = staging / out.name
    enc = bag.StepEncoder(task.region_names)
    world = World(task)
    rng = np.random.default_rng(seed)
    t0 = time.monotonic()
    custom = {
        "acrl.source": "generate_demos",
        **provenance(policy.kind, policy.sha256, task.to_dict()),
    }
    with bag.BagWriter(tmp, storage, custom_data=custom) as writer:
        done = 0
        while done < runs:
            n = min(batch_runs, runs - done)
            s0 = world.random_states(rng, n) if starts is None else starts[done : done + n]
            ro = rollout(
                policy,
                task,
                n,
                steps,
                seed=int(rng.integers(2**31)),
                deterministic=deterministic,
                starts=s0,
                keep_actions=True,
            )
            # run-major order: run k, step t is global step (done + k) * steps + t
            flat = {
                "states": ro.states.transpose(1, 0, 2).reshape(-1, 2),
                "actions": ro.actions.transpose(1, 0, 2).reshape(-1, 2),
                "rewards": ro.rewards.transpose(1, 0, 2).reshape(-1, task.num_regions),
                "lambdas": ro.lambdas.transpose(1, 0, 2).reshape(-1, task.num_regions),
            }
            t_in_run = np.tile(np.arange(steps), n)
            msgs = enc.encode(
                t_in_run,
                flat["states"],
                flat["actions"],
                flat["rewards"].astype(np.float64),
                flat["lambdas"],
            )
            writer.write_steps(msgs, done * steps)
            done += n
    tmp.rename(out)
    staging.rmdir()
    return {
        "bag": str(out),
        "runs": runs,
        "steps": steps,
        "transitions": runs * steps,
        "wall_s": round(time.monotonic() - t0, 2),
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Write expert demonstrations as a bag.")
    ap.add_argument("--policy", required=True)
    ap.add_argument("--out", required=True, help="bag folder to create")
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--deterministic", action="store_true")
    ap.add_argument("--storage", default="mcap", choices=sorted(bag.STORAGES))
    ap.add_argument("--task-config", default=None)
    args = ap.parse_args(argv)
    try:
        task = load_task_config(args.task_config)
        policy = load_policy(args.policy, task=task)
        if not policy.is_expert:
            raise PolicyFileError(f"{args.policy}: a distilled policy; demos need an expert")
        if Path(args.out).exists():
            raise FileExistsError(f"{args.out}: exists already; generate_demos never overwrites")
        if args.runs < 1 or args.steps < 1:
            raise ValueError("--runs and --steps must be >= 1")
    except (ConfigError, PolicyFileError, FileExistsError, ValueError) as exc:
        sys.exit(f"generate_demos: error: {exc}")
    rep = generate_demos(
        policy, task, args.out, args.runs, args.steps, args.seed, args.deterministic, args.storage
    )
    print(
        f"{rep['transitions']} transitions ({args.runs} runs x {args.steps} steps) in "
        f"{rep['wall_s']:.1f} s -> {args.out}"
    )


if __name__ == "__main__":
    main()
