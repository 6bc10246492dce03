"""Bag throughput: demo generation, the fast reader, against rosbags' own writer.

1. ``generate_demos`` of the expert for R runs x T steps (thesis: 10,000 x 1,000) into an MCAP
   bag: wall time (rollout, vectorised encoding and bulk chunk writing).
2. ``read_bag`` of that bag (every chunk's CRC checked): transitions/s.
3. Baseline in the same run: rosbags ``Writer.write`` one message at a time for the same
   pre-serialised messages (a slice of the steps), transitions/s, and the extrapolated time
   for all R x T; a raw write of as many bytes, and a CRC-32 pass over the bag (what the
   chunk checksums add).
4. Sharded: ``generate_demos --workers N`` (Ray tasks, one storage file each) of the same runs,
   against the bare batched rollout of the same transitions (rollout only: no encoding, no
   writing) in this process; where the workers' time went (rollout, CDR encoding, writing).

    python bench/bags.py --policy out/quick/expert.json [--runs 10000 --steps 1000] [--workers 2]
Goals: generation <= 120 s for 10,000 x 1,000; reading >= 1M transitions/s; sharded generation
<= 1.5x the bare rollout.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from isal.isal_zlib import crc32  # the CRC-32 of zlib, as the bag writer computes it

from acrl_policy.policy_file import load_policy
from acrl_sim import bag
from acrl_sim.world import load_task_config
from gail_trainer.expert.generate_demos import generate_demos, plan_batches
from gail_trainer.report.evaluation import rollout


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="out/quick/expert.json")
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--baseline-steps", type=int, default=100_000)
    ap.add_argument("--dir", default=None, help="where to write (default: a temp dir)")
    ap.add_argument("--workers", type=int, default=2, help="Ray workers of the sharded case")
    args = ap.parse_args()
    task = load_task_config(None)
    policy = load_policy(args.policy, task.num_regions)
    root = Path(args.dir or tempfile.mkdtemp(prefix="acrl-bench-"))
    try:
        n = args.runs * args.steps
        t0 = time.monotonic()
        generate_demos(policy, task, root / "demos", args.runs, args.steps, seed=0)
        gen = time.monotonic() - t0
        size = sum(f.stat().st_size for f in (root / "demos").iterdir())
        t0 = time.monotonic()
        tr = bag.read_bag(root / "demos", task.num_regions)
        read = time.monotonic() - t0
        assert len(tr) == n
        # baseline: rosbags writer, one pre-serialised message at a time
        k = min(args.baseline_steps, n)
        ro = rollout(
            policy,
            task,
            runs=max(1, k // args.steps),
            steps=min(k, args.steps),
            seed=1,
            keep_actions=True,
        )
        flat = [
            x.transpose(1, 0, 2).reshape(-1, x.shape[-1])
            for x in (ro.states, ro.actions, ro.rewards.astype(np.float64), ro.lambdas)
        ]
        steps_in_run = np.tile(np.arange(ro.rewards.shape[0]), ro.rewards.shape[1])
        msgs = bag.StepEncoder(task.region_names).encode(steps_in_run, *flat)
        order = [t for t, _ in sorted(bag.SCHEMA.items(), key=lambda kv: kv[1][1])]
        rows = [[bytes(msgs[t][i]) for t in order] for i in range(len(steps_in_run))]
        w = bag.BagWriter(root / "baseline")
        t0 = time.monotonic()
        for i, row in enumerate(rows):
            for topic, raw in zip(order, row, strict=True):
                w.writer.write(w.connections[topic], bag.log_time(i, topic), raw)
        w.close()
        base = time.monotonic() - t0
        base_rate = len(rows) / base
        # the disk in the same run: a raw write of as many bytes (1 MiB blocks, as the chunks)
        block = np.random.default_rng(0).integers(0, 256, 2**20, dtype=np.uint8).tobytes()
        t0 = time.monotonic()
        with open(root / "raw.bin", "wb") as f:
            for _ in range(size // len(block)):
                f.write(block)
        raw = time.monotonic() - t0
        (root / "raw.bin").unlink()
        # what the chunk CRCs cost: CRC-32 of every byte of the bag once, from memory
        t0 = time.monotonic()
        crc_bytes = 0
        for f in (root / "demos").glob("*.mcap"):
            with open(f, "rb") as fh:
                while chunk := fh.read(2**24):
                    crc32(chunk)
                    crc_bytes += len(chunk)
        crc = time.monotonic() - t0
        print(
            f"demo generation: {n} transitions ({args.runs} x {args.steps}) in {gen:.1f} s "
            f"({n / gen:,.0f}/s, {size / 2**30:.2f} GiB)   goal <= 120 s for 10M"
        )
        print(f"reader: {n / read:,.0f} transitions/s ({read:.2f} s)   goal >= 1,000,000/s")
        print(
            f"rosbags Writer.write, pre-serialised: {base_rate:,.0f} transitions/s "
            f"-> {n / base_rate:.1f} s for {n}; generation is {(n / gen) / base_rate:.1f}x "
            f"its rate"
        )
        print(
            f"raw write of the same {size / 2**30:.2f} GiB: {raw:.1f} s; CRC-32 of the bag "
            f"({crc_bytes / 2**30:.2f} GiB): {crc:.1f} s"
        )
        print(
            f"bags: generation {gen / raw:.2f}x a raw write of its bytes, reading "
            f"{n / read / 1e6:.2f}M transitions/s, checksums {crc / gen:.1%} of generation"
        )
        del tr
        shutil.rmtree(root / "demos")
        # sharded: the same runs by Ray workers, against the bare batched rollout of them
        t0 = time.monotonic()
        for b in plan_batches(task, args.runs, 0, 500):
            rollout(policy, task, b.n, args.steps, seed=b.seed, starts=b.starts, keep_actions=True)
        bare = time.monotonic() - t0
        t0 = time.monotonic()
        rep = generate_demos(
            policy, task, root / "sharded", args.runs, args.steps, seed=0, workers=args.workers
        )
        sharded = time.monotonic() - t0
        assert len(bag.read_bag(root / "sharded", task.num_regions)) == n
        spent = rep["spent_s"]
        cpu = sum(spent.values())
        print(
            f"bare batched rollout of the same {n} transitions, one process: {bare:.1f} s; "
            f"the {rep['workers']} workers' time: "
            + ", ".join(f"{k[:-2]} {v:.1f} s ({v / cpu:.0%})" for k, v in spent.items())
            + f"; Ray start-up, planning and merging {sharded - cpu / rep['workers']:.1f} s"
        )
        print(
            f"the disk's floor: the raw write of the same {size / 2**30:.2f} GiB above took "
            f"{raw / bare:.2f}x the bare rollout; sharded generation took {sharded / raw:.2f}x "
            f"that raw write (one process: {gen / raw:.2f}x), {gen / sharded:.2f}x faster than "
            "one process"
        )
        print(
            f"sharded generation: {n / 1e6:g}M transitions in {sharded:.1f} s with "
            f"{rep['workers']} workers, {sharded / bare:.2f}x the bare batched rollout of the "
            "same transitions measured in the same run   goal <= 1.5"
        )
    finally:
        if not args.dir:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
