"""Sweep scaling on Ray Tune: the same 4-trial sweep with 1 and with 2 local Ray workers.

Each trial trains an expert for a fixed budget (no stop at the criterion) and evaluates it, on
the tiny profile with one torch thread, so the four trials cost the same. Both sweeps run in
this process, each with its own Ray start and shutdown (included in its wall time), after a
1-trial warm-up sweep (the first trial of a run also reads torch and SB3 from disk). Ray's
start-up overhead is measured alone in the same run: init, one empty task, shutdown.

    python bench/sweep_scaling.py [--steps 80000] [--trials 4]
Goal: speedup 2 workers / 1 worker >= 1.7 on 2 cores.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import yaml

from gail_trainer.cluster import ray_session
from gail_trainer.pipeline.sweep import load_grid, run_sweep


def ray_overhead() -> float:
    import ray

    t0 = time.monotonic()
    with ray_session(None, 2):
        ray.get(ray.remote(num_cpus=1)(lambda: 0).remote())
    return time.monotonic() - t0


def write_grid(path: Path, trials: int, steps: int) -> Path:
    path.write_text(
        yaml.safe_dump(
            {
                "name": "scaling",
                "profile": "tiny",
                "stages": ["expert"],
                "seeds": list(range(trials)),
                "set": {
                    "expert.total_steps": steps,
                    "expert.stop_on_criterion": False,
                    "expert.eval_every": steps,
                },
            }
        )
    )
    return path


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=80_000, help="expert steps per trial")
    ap.add_argument("--trials", type=int, default=4)
    args = ap.parse_args()
    root = Path(tempfile.mkdtemp(prefix="acrl-sweep-bench-"))
    try:
        run_sweep(load_grid(write_grid(root / "warm.yaml", 1, 2000)), root / "warm", 1)
        grid = load_grid(write_grid(root / "grid.yaml", args.trials, args.steps))
        overhead = ray_overhead()
        walls = {}
        for workers in (1, 2):
            t0 = time.monotonic()
            run_sweep(grid, root / f"w{workers}", workers=workers)
            walls[workers] = time.monotonic() - t0
            print(
                f"{args.trials} trials x {args.steps} expert steps, {workers} worker(s): "
                f"{walls[workers]:.1f} s ({walls[workers] / args.trials:.1f} s a trial)",
                flush=True,
            )
        print(
            f"Ray start-up and shutdown alone (one empty task): {overhead:.1f} s, "
            f"{overhead / walls[2]:.0%} of the 2-worker sweep"
        )
        print(f"sweep speedup 2 workers / 1 worker: {walls[1] / walls[2]:.2f}")
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
