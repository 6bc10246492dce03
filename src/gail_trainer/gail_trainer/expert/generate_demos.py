"""generate_demos: expert demonstrations under Algorithm 2, written as a bag in the recorder's
schema (a trainer cannot tell it from a recorded run).

Runs are rolled out in batches with :func:`gail_trainer.report.evaluation.rollout` (the same
dynamics as the live graph), encoded with :class:`acrl_sim.bag.StepEncoder` (numpy, no
per-message objects) and written run after run. Every batch's start states and seed are drawn
first (:func:`plan_batches`), so ``--workers N`` (Ray tasks, each writing a contiguous share of
the batches to a storage file of its own, one bag listing them all) writes the transitions of
one process with the same seed. The bag is written under a temporary name and renamed when
complete, so an interrupted run never leaves a bag that looks finished.

    generate_demos --policy out/quick/expert.json --runs 10000 --steps 1000 --out out/demos \
        [--workers 2] [--address HEAD:6379] [--compression none|lz4|zstd]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from acrl_policy.policy_file import Policy, PolicyFileError, load_policy
from acrl_sim import bag
from acrl_sim.interfaces import provenance
from acrl_sim.world import ConfigError, TaskConfig, World, load_task_config
from gail_trainer.report.evaluation import rollout
from gail_trainer.threads import one_blas_thread


@dataclass
class Batch:
    """``n`` runs from global run ``first_run`` on: their start states and rollout seed."""

    first_run: int
    n: int
    starts: np.ndarray
    seed: int


def plan_batches(
    task: TaskConfig, runs: int, seed: int, batch_runs: int, starts: np.ndarray | None = None
) -> list[Batch]:
    """Every batch's start states and seed, drawn in order from one generator seeded ``seed``.
    A batch's runs depend on nothing else, so any split of the batches over workers writes the
    same transitions as one process."""
    world = World(task)
    rng = np.random.default_rng(seed)
    plan = []
    for first in range(0, runs, batch_runs):
        n = min(batch_runs, runs - first)
        s0 = world.random_states(rng, n) if starts is None else starts[first : first + n]
        plan.append(Batch(first, n, np.asarray(s0, dtype=np.float64), int(rng.integers(2**31))))
    return plan


def write_shard(
    policy: Policy,
    task: TaskConfig,
    batches: list[Batch],
    path: Path,
    steps: int,
    deterministic: bool,
    storage: str,
    custom: dict[str, str],
    compression: str | None = None,
) -> dict[str, float]:
    """Roll out ``batches`` and write them to the bag folder ``path`` at their global steps;
    the seconds spent in the rollout, the CDR encoding and the writing.

    One thread rolls out, encodes and builds the chunks; only the file's writes run on a
    second (``write_behind``), since the write system call releases the GIL. Building the
    chunks on the second thread as well was measured (``bench/bags.py``, 10M transitions on
    2 cores): the rollout, a Python loop of small array operations, then waited for the GIL
    and took 2.4x as long.

    The rollout's matrix products keep to one BLAS thread, in every process: OpenBLAS's
    results depend on its thread count (so the same seed would write other bytes on a machine
    with more cores, or in a Ray worker, which has one), and its second thread gains nothing
    for these small products but costs 10x when another process holds the other core
    (``bench/bags.py``: docs/bags.md)."""
    enc = bag.StepEncoder(task.region_names)
    spent = {"rollout_s": 0.0, "encode_s": 0.0, "write_s": 0.0}
    with (
        one_blas_thread(),
        bag.BagWriter(
            path, storage, custom_data=custom, compression=compression, write_behind=True
        ) as writer,
    ):
        for b in batches:
            t0 = time.monotonic()
            ro = rollout(
                policy,
                task,
                b.n,
                steps,
                seed=b.seed,
                deterministic=deterministic,
                starts=b.starts,
                keep_actions=True,
            )
            t1 = time.monotonic()
            # run-major order: run k, step t is global step (first_run + k) * steps + t
            flat = [
                x.transpose(1, 0, 2).reshape(-1, x.shape[-1])
                for x in (ro.states, ro.actions, ro.rewards.astype(np.float64), ro.lambdas)
            ]
            runs = np.repeat(b.first_run + np.arange(b.n), steps)  # a run's identity: its index
            msgs = enc.encode(np.tile(np.arange(steps), b.n), *flat, runs=runs)
            t2 = time.monotonic()
            writer.write_steps(msgs, b.first_run * steps)
            t3 = time.monotonic()
            spent["rollout_s"] += t1 - t0
            spent["encode_s"] += t2 - t1
            spent["write_s"] += t3 - t2
        t3 = time.monotonic()
    spent["write_s"] += time.monotonic() - t3  # the index and metadata written on close
    return spent


def _shard_task(
    metadata, weights, task_dict, batches, path, steps, deterministic, storage, custom, compression
):
    """A Ray worker's shard: the policy is rebuilt (and checked) from its arrays."""
    from acrl_sim.world import task_config_from_dict

    policy = Policy(metadata, weights)
    task = task_config_from_dict(task_dict)
    return write_shard(
        policy, task, batches, Path(path), steps, deterministic, storage, custom, compression
    )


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
    workers: int = 1,
    address: str | None = None,
    compression: str | None = None,
) -> dict:
    """Write ``runs`` x ``steps`` expert transitions to the bag folder ``out``.

    ``workers`` > 1: the batches are split into that many contiguous shards, each written by a
    Ray task to its own storage file; the bag's ``metadata.yaml`` lists them all (one bag of
    several files, as ``ros2 bag record --max-bag-size`` writes). The transitions are those of
    one process with the same seed. ``address``: a Ray cluster to join (the bag folder must
    then be on storage that every host sees)."""
    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out}: exists already; generate_demos never overwrites")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if compression is not None and compression not in bag.COMPRESSIONS:
        raise ValueError(f"compression {compression!r} is not one of {sorted(bag.COMPRESSIONS)}")
    staging = out.with_name(f".{out.name}.partial")  # bag folder and file keep their names
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    tmp = staging / out.name
    t0 = time.monotonic()
    custom = {
        "acrl.source": "generate_demos",
        **provenance(policy.kind, policy.sha256, task.to_dict()),
    }
    plan = plan_batches(task, runs, seed, batch_runs, starts)
    args = (steps, deterministic, storage, custom, compression)
    shards = min(workers, len(plan))
    if shards == 1:
        spent = [write_shard(policy, task, plan, tmp, *args)]
    else:
        spent = _write_sharded(policy, task, plan, shards, staging, tmp, args, address)
    tmp.rename(out)
    staging.rmdir()
    return {
        "bag": str(out),
        "runs": runs,
        "steps": steps,
        "transitions": runs * steps,
        "workers": shards,
        "wall_s": round(time.monotonic() - t0, 2),
        # summed over the workers: CPU-seconds of each part
        "spent_s": {k: round(sum(s[k] for s in spent), 2) for k in spent[0]},
    }


def _write_sharded(policy, task, plan, shards, staging, tmp, args, address) -> list[dict]:
    import ray

    from gail_trainer.cluster import ray_session

    with ray_session(address, num_cpus=shards):
        remote = ray.remote(num_cpus=1, max_retries=0)(_shard_task)
        parts = np.array_split(np.arange(len(plan)), shards)
        folders = [staging / f"shard_{i}" for i in range(shards)]
        futures = [
            remote.remote(
                policy.metadata,
                policy.weights,
                task.to_dict(),
                [plan[j] for j in idx],
                str(folder),
                *args,
            )
            for idx, folder in zip(parts, folders, strict=True)
        ]
        spent = ray.get(futures)
    bag.merge_bags(folders, tmp)
    return spent


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Write expert demonstrations as a bag.")
    ap.add_argument("--policy", required=True)
    ap.add_argument("--out", required=True, help="bag folder to create")
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--deterministic", action="store_true")
    ap.add_argument("--storage", default="mcap", choices=sorted(bag.STORAGES))
    ap.add_argument(
        "--compression",
        default=None,
        choices=sorted(bag.COMPRESSIONS),
        help=f"MCAP chunk compression (default {bag.DEFAULT_COMPRESSION}; bench/bags.py "
        "measures each)",
    )
    ap.add_argument("--task-config", default=None)
    ap.add_argument(
        "--workers",
        type=int,
        default=1,
        help="Ray tasks writing shards of the bag (one storage file each); 1: no Ray",
    )
    ap.add_argument("--address", default=None, help="a Ray cluster to join (default: local)")
    args = ap.parse_args(argv)
    try:
        task = load_task_config(args.task_config)
        policy = load_policy(args.policy, task=task)
        if not policy.is_expert:
            raise PolicyFileError(f"{args.policy}: a distilled policy; demos need an expert")
        if Path(args.out).exists():
            raise FileExistsError(f"{args.out}: exists already; generate_demos never overwrites")
        if args.runs < 1 or args.steps < 1 or args.workers < 1:
            raise ValueError("--runs, --steps and --workers must be >= 1")
    except (ConfigError, PolicyFileError, FileExistsError, ValueError) as exc:
        sys.exit(f"generate_demos: error: {exc}")
    try:
        rep = generate_demos(
            policy,
            task,
            args.out,
            args.runs,
            args.steps,
            args.seed,
            args.deterministic,
            args.storage,
            workers=args.workers,
            address=args.address,
            compression=args.compression,
        )
    except bag.BagError as exc:  # e.g. the disk filled up: the bag stays unfinished, unnamed
        sys.exit(f"generate_demos: error: {exc}")
    split = ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in rep["spent_s"].items())
    print(
        f"{rep['transitions']} transitions ({args.runs} runs x {args.steps} steps) in "
        f"{rep['wall_s']:.1f} s with {rep['workers']} worker(s) -> {args.out} ({split})"
    )


if __name__ == "__main__":
    main()
