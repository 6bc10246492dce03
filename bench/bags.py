"""Bag throughput: demo generation, the writer, the fast reader, for each chunk compression.

Baselines measured in the same run (absolute times here are noisy):

* a **raw write** of as many bytes as each bag holds (1 MiB blocks, as the chunks);
* the **bare batched rollout** of the same transitions in one process (no encoding, no
  writing): what sharded generation is held to;
* rosbags' ``Writer.write``, one pre-serialised message at a time, on a slice of the steps.

For each codec (``none``, ``lz4``, ``zstd``):

1. ``generate_demos`` of the expert, R runs x T steps (thesis: 10,000 x 1,000), one process:
   wall time against the raw write of its bytes, bytes per transition, where the time went
   (the rollout, the encoding and the chunks on the main thread; the file's writes behind
   them on a thread of their own);
2. ``read_bag`` of that bag, warm (just written, so in the page cache), every chunk's CRC and
   every step checked: transitions/s;
3. ``generate_demos --workers N`` of the same runs: against the bare rollout. The call starts
   a local Ray and stops it, which is part of what a user waits for; the default codec's is
   also run inside a running Ray session whose workers are up (as in a sweep, or with
   ``--address`` on a cluster), so that the two say what Ray's start costs.

And the writer alone: :meth:`BagWriter.write_steps` of pre-encoded steps against a raw write of
the bytes it wrote (what "a writer that costs its bytes" means), and a CRC-32 pass over the
uncompressed bag (what the chunk checksums add).

    python bench/bags.py --policy out/quick/expert.json [--runs 10000 --steps 1000] \
        [--workers 2] [--codecs none lz4 zstd]

Last line: ``bags: generation Gx a raw write of its bytes (goal <= 1.2), sharded Sx the bare
rollout (goal <= 1.5; W in a running Ray session), reading R M transitions/s (goal >= 2),
compressed Cx smaller, checksums K% of generation``. G: uncompressed, the case "a writer that
costs its bytes" is about (a compressed bag's raw write is a fraction of the rollout); S and W:
the default codec; R: the slowest codec; C: the smallest codec's bytes against none's; K:
none's. The line before it gives G's floor in one process: the bare rollout alone against the
same raw write.

The bare rollout keeps to one BLAS thread, as the generator does (why: its ``write_shard``).
"""

from __future__ import annotations

import argparse
import json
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
from gail_trainer.threads import one_blas_thread

BLOCK = np.random.default_rng(0).integers(0, 256, 2**20, dtype=np.uint8).tobytes()


def raw_write(path: Path, nbytes: int) -> float:
    """Seconds to write ``nbytes`` (rounded up to 1 MiB blocks) to a new file, then delete it."""
    t0 = time.monotonic()
    with open(path, "wb") as f:
        for _ in range(max(1, -(-nbytes // len(BLOCK)))):
            f.write(BLOCK)
    dt = time.monotonic() - t0
    path.unlink()
    return dt


def bag_bytes(folder: Path) -> int:
    return sum(f.stat().st_size for f in folder.glob("*.mcap"))


def pre_encoded(policy, task, steps: int, total: int):
    """Messages of ``total`` steps (runs of ``steps``), encoded once, for the writer alone."""
    ro = rollout(policy, task, runs=max(1, total // steps), steps=steps, seed=1, keep_actions=True)
    flat = [
        x.transpose(1, 0, 2).reshape(-1, x.shape[-1])
        for x in (ro.states, ro.actions, ro.rewards.astype(np.float64), ro.lambdas)
    ]
    steps_in_run = np.tile(np.arange(ro.rewards.shape[0]), ro.rewards.shape[1])
    return bag.StepEncoder(task.region_names).encode(steps_in_run, *flat)


def writer_alone(root: Path, msgs: dict, repeats: int) -> tuple[float, float, int]:
    """``write_steps`` of ``msgs`` ``repeats`` times into an uncompressed bag (in turn, no
    write-behind): its seconds, a raw write of its bytes, the bytes."""
    n = len(next(iter(msgs.values())))
    t0 = time.monotonic()
    with bag.BagWriter(root / "writer", compression="none") as w:
        for r in range(repeats):
            w.write_steps(msgs, r * n)
    dt = time.monotonic() - t0
    size = bag_bytes(root / "writer")
    shutil.rmtree(root / "writer")
    return dt, raw_write(root / "raw.bin", size), size


def rosbags_writer(root: Path, msgs: dict) -> float:
    """rosbags' own ``Writer.write``, one message at a time: steps per second."""
    order = [t for t, _ in sorted(bag.SCHEMA.items(), key=lambda kv: kv[1][1])]
    n = len(msgs[order[0]])
    rows = [[bytes(msgs[t][i]) for t in order] for i in range(n)]
    w = bag.BagWriter(root / "baseline", compression="none")
    t0 = time.monotonic()
    for i, row in enumerate(rows):
        for topic, raw in zip(order, row, strict=True):
            w.writer.write(w.connections[topic], bag.log_time(i, topic), raw)
    w.close()
    dt = time.monotonic() - t0
    shutil.rmtree(root / "baseline")
    return n / dt


def crc_pass(folder: Path) -> float:
    t0 = time.monotonic()
    for f in folder.glob("*.mcap"):
        with open(f, "rb") as fh:
            while chunk := fh.read(2**24):
                crc32(chunk)
    return time.monotonic() - t0


def warm_sharded(policy, task, path: Path, runs: int, steps: int, workers: int, codec) -> float:
    """Seconds of ``generate_demos --workers`` inside a running Ray session whose workers
    have imported the generator (the session's start is not timed)."""
    import ray

    from gail_trainer.cluster import ray_session

    def up() -> str:
        import gail_trainer.expert.generate_demos as g

        return g.__name__

    with ray_session(None, num_cpus=workers):
        ray.get([ray.remote(num_cpus=1)(up).remote() for _ in range(workers)])
        t0 = time.monotonic()
        generate_demos(policy, task, path, runs, steps, 0, workers=workers, compression=codec)
        dt = time.monotonic() - t0
    assert len(bag.read_bag(path, task.num_regions)) == runs * steps
    shutil.rmtree(path)
    return dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--policy", default="out/quick/expert.json")
    ap.add_argument("--runs", type=int, default=10_000)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--baseline-steps", type=int, default=100_000)
    ap.add_argument("--dir", default=None, help="where to write (default: a temp dir)")
    ap.add_argument("--workers", type=int, default=2, help="Ray workers of the sharded case")
    ap.add_argument("--codecs", nargs="+", default=list(bag.COMPRESSIONS))
    ap.add_argument("--out", default="out/bench", help="bags.json goes here")
    args = ap.parse_args()
    unknown = sorted(set(args.codecs) - set(bag.COMPRESSIONS))
    if unknown:
        ap.error(f"--codecs: {unknown} not in {sorted(bag.COMPRESSIONS)}")
    task = load_task_config(None)
    policy = load_policy(args.policy, task.num_regions)
    root = Path(args.dir or tempfile.mkdtemp(prefix="acrl-bench-"))
    n = args.runs * args.steps
    rows: dict[str, dict] = {}
    try:
        t0 = time.monotonic()
        with one_blas_thread():
            for b in plan_batches(task, args.runs, 0, 500):
                rollout(
                    policy, task, b.n, args.steps, seed=b.seed, starts=b.starts, keep_actions=True
                )
        bare = time.monotonic() - t0
        print(f"bare batched rollout of {n:,} transitions, one process: {bare:.1f} s")
        for codec in args.codecs:
            demos = root / f"demos_{codec}"
            t0 = time.monotonic()
            rep = generate_demos(policy, task, demos, args.runs, args.steps, 0, compression=codec)
            gen = time.monotonic() - t0
            size = bag_bytes(demos)
            raw = raw_write(root / "raw.bin", size)
            t0 = time.monotonic()
            tr = bag.read_bag(demos, task.num_regions)
            read = time.monotonic() - t0
            assert len(tr) == n
            del tr
            crc = crc_pass(demos) if codec == "none" else None
            shutil.rmtree(demos)
            t0 = time.monotonic()
            sh = generate_demos(
                policy,
                task,
                root / "sharded",
                args.runs,
                args.steps,
                0,
                workers=args.workers,
                compression=codec,
            )
            sharded = time.monotonic() - t0
            assert len(bag.read_bag(root / "sharded", task.num_regions)) == n
            shutil.rmtree(root / "sharded")
            rows[codec] = {
                "generation_s": round(gen, 2),
                "bytes": size,
                "bytes_per_transition": round(size / n, 1),
                "raw_write_s": round(raw, 2),
                "generation_over_raw": round(gen / raw, 3),
                "spent_s": rep["spent_s"],
                "read_per_s": round(n / read),
                "sharded_s": round(sharded, 2),
                "sharded_over_bare": round(sharded / bare, 3),
                "sharded_spent_s": sh["spent_s"],
                "crc_s": None if crc is None else round(crc, 2),
            }
            r = rows[codec]
            split = ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in rep["spent_s"].items())
            print(
                f"{codec}: generation {gen:.1f} s = {gen / raw:.2f}x a raw write of its "
                f"{size / 2**30:.2f} GiB ({raw:.1f} s), {r['bytes_per_transition']} bytes per "
                f"transition ({split}); reading {n / read / 1e6:.2f}M transitions/s; sharded on "
                f"{sh['workers']} workers {sharded:.1f} s = {sharded / bare:.2f}x the bare rollout"
            )
        k = min(args.baseline_steps, n)
        msgs = pre_encoded(policy, task, min(k, args.steps), k)
        repeats = max(1, 1_000_000 // k)
        w, w_raw, w_size = writer_alone(root, msgs, repeats)
        base_rate = rosbags_writer(root, msgs)
        print(
            f"the writer alone: write_steps of {repeats * k:,} pre-encoded steps in {w:.2f} s = "
            f"{w / w_raw:.2f}x a raw write of its {w_size / 2**20:.0f} MiB; rosbags' "
            f"Writer.write one message at a time: {base_rate:,.0f} steps/s, "
            f"{(repeats * k / w) / base_rate:.1f}x slower"
        )
        default = rows.get(bag.DEFAULT_COMPRESSION) or next(iter(rows.values()))
        plain = rows.get("none") or default
        codec = bag.DEFAULT_COMPRESSION if bag.DEFAULT_COMPRESSION in rows else next(iter(rows))
        warm = warm_sharded(policy, task, root / "warm", args.runs, args.steps, args.workers, codec)
        default["warm_sharded_s"] = round(warm, 2)
        default["warm_sharded_over_bare"] = round(warm / bare, 3)
        print(
            f"{codec}: sharded on {args.workers} workers in a running Ray session {warm:.1f} s = "
            f"{warm / bare:.2f}x the bare rollout (started and stopped by the call: "
            f"{default['sharded_s']:.1f} s)"
        )
        print(
            f"generation's floor in one process: the bare rollout alone is "
            f"{bare / plain['raw_write_s']:.2f}x the raw write of the "
            f"{'uncompressed' if 'none' in rows else bag.DEFAULT_COMPRESSION} bytes"
        )
        slowest = min(rows, key=lambda c: rows[c]["read_per_s"])
        smallest = min(rows, key=lambda c: rows[c]["bytes"])
        ratio = rows["none"]["bytes"] / rows[smallest]["bytes"] if "none" in rows else 1.0
        crc = rows.get("none", {}).get("crc_s")
        check = f"{crc / rows['none']['generation_s']:.1%}" if crc is not None else "n/a"
        summary = (
            f"bags: generation {plain['generation_over_raw']:.2f}x a raw write of its bytes "
            f"(goal <= 1.2), sharded {default['sharded_over_bare']:.2f}x the bare rollout "
            f"(goal <= 1.5; {default['warm_sharded_over_bare']:.2f}x in a running Ray session), "
            f"reading {rows[slowest]['read_per_s'] / 1e6:.2f}M transitions/s "
            f"(goal >= 2), compressed {ratio:.2f}x smaller, checksums {check} of generation"
        )
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "bags.json").write_text(
            json.dumps(
                {
                    "transitions": n,
                    "workers": args.workers,
                    "bare_rollout_s": round(bare, 2),
                    "default_compression": bag.DEFAULT_COMPRESSION,
                    "codecs": rows,
                    "writer_alone": {
                        "steps": repeats * k,
                        "s": round(w, 2),
                        "raw_write_s": round(w_raw, 2),
                        "over_raw": round(w / w_raw, 3),
                        "rosbags_steps_per_s": round(base_rate),
                    },
                    "summary": summary,
                },
                indent=1,
            )
            + "\n"
        )
        print(f"default {bag.DEFAULT_COMPRESSION}; slowest to read {slowest}; smallest {smallest}")
        print(summary)
    finally:
        if not args.dir:
            shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
