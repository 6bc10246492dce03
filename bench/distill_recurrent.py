"""Recurrent distillation: training wall time and the expert's own criterion, per seed.

    python bench/distill_recurrent.py [--expert out/quick/expert.json]
        [--demos out/quick/bags/demos] [--seeds 0 1 2] [--task-config TASK.yaml]
        [--set key=value ...]

For each seed, sequence BC (``train_distilled --kind recurrent``, default profile) on the demo
bag, then, on the exported policy:

* the criterion, the expert's own: per region mean >= c_i and worst run >= c_i - 0.01 over
  100 runs x 5,000 steps (seed 0, never used in training);
* the imitation JS to the demos under their protocol, against 2 x the demos' split-half of the
  same size;
* the JS to the expert under the evaluation protocol, against the expert's split-half;
* the R^2 of a linear readout of the memory onto lambda.

The expert is evaluated the same way for reference, and its imitation JS is measured with its
actions put through the profile's K direction bins (``demos.BinnedActions``): the floor the
learners' action form sets. Its entropy of the K-bin direction given (s, lambda) over demo
states is the floor of the learners' held-out NLL, printed beside each seed's. The seeds run
one after the other (one torch and one BLAS thread each), so each wall time is one training
on this machine. Before them, one training batch of the demos (``batch_runs`` whole runs) is
timed forward and backward through ``torch.nn.GRU`` and through the numpy scan the trainer
uses (``recurrent.GRUScan``), in alternation in the same run, and the ratio is printed. The
last line is ``recurrent criterion met: K/N seeds; train wall ...; scan ...x torch's GRU``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from acrl_policy.policy_file import load_policy
from acrl_sim.world import load_task_config
from gail_trainer.distill.demos import (
    BinnedActions,
    Demos,
    direction_bins,
    imitation_js,
    load_demos,
)
from gail_trainer.distill.recurrent import (
    make_net,
    masked_nll,
    net_to_policy,
    run_sequences,
    train_recurrent,
)
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.report.evaluation import evaluate, memory_probe, occupancy_js, rollout
from gail_trainer.threads import set_threads


def regions_line(ev: dict) -> str:
    return ", ".join(f"{n} {r['mean']:.4f}/{r['worst']:.4f}" for n, r in ev["regions"].items())


def expert_bin_entropy(
    expert, demos: Demos, k: int, states: int = 5000, draws: int = 400, seed: int = 3
) -> float:
    """The expert's entropy of its direction bin given (s, lambda), in nats, over ``states``
    demo states, from ``draws`` samples of its action at each (the Miller-Madow corrected
    plug-in estimate): the held-out NLL that no lambda-free policy can go below."""
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(demos), size=min(states, len(demos)), replace=False)
    obs = expert.observe(demos.states[idx], demos.lambdas[idx])
    counts = np.zeros((len(idx), k))
    rows = np.arange(len(idx))
    for _ in range(draws):
        counts[rows, direction_bins(expert.raw_action(obs, rng), k)] += 1.0  # one per row
    p = counts / draws
    plug_in = -np.sum(p * np.log(np.where(p > 0, p, 1.0)), axis=1)
    return float(np.mean(plug_in + ((counts > 0).sum(axis=1) - 1) / (2 * draws)))


def scan_speed(cfg: dict, task, demos: Demos, reps: int = 5) -> tuple[float, float]:
    """Median seconds of one training batch's forward and backward (the network's NLL, as the
    trainer takes it): through ``torch.nn.GRU``, and through the numpy scan, in alternation."""
    set_threads(cfg["torch_threads"])
    torch.manual_seed(0)
    net = make_net(cfg, task)
    pol = net_to_policy(net, task, region_inputs=cfg["region_inputs"])
    obs, bins, mask = run_sequences(demos, cfg["directions"], pol)
    batch = slice(0, cfg["batch_runs"])

    def seconds(scan: bool) -> float:
        net.scan = scan
        t0 = time.perf_counter()
        masked_nll(net, obs[batch], bins[batch], mask[batch]).backward()
        net.zero_grad()
        return time.perf_counter() - t0

    times: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(reps):
        for scan in (False, True):
            times[scan].append(seconds(scan))
    return float(np.median(times[False])), float(np.median(times[True]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--expert", default="out/quick/expert.json")
    ap.add_argument("--demos", nargs="+", default=["out/quick/bags/demos"])
    ap.add_argument(
        "--seeds", type=int, nargs="*", default=[0, 1, 2], help="none: the reference lines only"
    )
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE")
    ap.add_argument("--json", default=None, help="also write the figures here")
    args = ap.parse_args()
    task = load_task_config(args.task_config)
    expert = load_policy(args.expert, task.num_regions)
    tr = load_demos(args.demos, task)
    demos = Demos(tr, task)
    ev_e, ro_e = evaluate(expert, task, 100, 5000, seed=0)
    ro_e1 = rollout(expert, task, 100, 5000, seed=1)
    split = occupancy_js(ro_e.states, ro_e1.states, task.size)
    print(
        f"demos: {demos.runs} runs x {demos.steps_per_run} steps; expert (100 x 5000, mean/worst)"
        f": {regions_line(ev_e)}; expert split-half JS {split:.5f}"
    )
    profile = load_profile(config_dir() / "recurrent.yaml", "default", args.set)
    k = profile["directions"]
    floor = imitation_js(BinnedActions(expert, k), task, demos, seed=2)
    print(
        f"the expert through {k} direction bins (the action form's floor): imitation JS "
        f"{floor['imitation_js']:.5f} (limit {floor['limit']:.5f})",
        flush=True,
    )
    entropy = expert_bin_entropy(expert, demos, k)
    print(
        f"the expert's own entropy of its {k}-bin direction given (s, lambda): {entropy:.4f} "
        "nats (the held-out NLL no lambda-free policy can go below)",
        flush=True,
    )
    t_torch, t_scan = scan_speed(profile, task, demos)
    print(
        f"one batch of {profile['batch_runs']} runs, forward + backward (median of 5): torch GRU "
        f"{t_torch:.3f} s, numpy scan {t_scan:.3f} s ({t_torch / t_scan:.2f}x)",
        flush=True,
    )
    results = []
    for seed in args.seeds:
        cfg = load_profile(config_dir() / "recurrent.yaml", "default", [*args.set, f"seed={seed}"])
        t0 = time.monotonic()
        policy, rep = train_recurrent(cfg, task, tr, progress=False)
        wall = time.monotonic() - t0
        ev, ro = evaluate(policy, task, 100, 5000, seed=0)
        im = imitation_js(policy, task, demos, seed=2)
        js = occupancy_js(ro.states, ro_e.states, task.size)
        probe = memory_probe(policy, task)
        ok = ev["meets_criterion"] and im["meets_js"]
        r2 = ", ".join(f"{n} {r['r2']:.3f}" for n, r in probe["regions"].items())
        print(
            f"seed {seed}: trained in {wall:.1f} s (epoch {rep['selected']['epoch']} exported, "
            f"held-out NLL {rep['selected']['heldout_nll']:.4f}); "
            f"{regions_line(ev)}; imitation JS {im['imitation_js']:.5f} (limit "
            f"{im['limit']:.5f}); JS to expert {js:.5f} ({js / split:.1f}x split-half); "
            f"memory R^2 {r2}; criterion {'met' if ok else 'NOT met'}",
            flush=True,
        )
        results.append(
            {
                "seed": seed,
                "train_wall_s": wall,
                "evaluation": {k: v for k, v in ev.items() if k != "regions"}
                | {"regions": {n: {**r, "per_run": None} for n, r in ev["regions"].items()}},
                "imitation": im,
                "js_to_expert": js,
                "expert_split_half_js": split,
                "memory_r2": {n: r["r2"] for n, r in probe["regions"].items()},
                "meets_criterion": ok,
                "history": rep["history"],
            }
        )
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    met = sum(r["meets_criterion"] for r in results)
    walls = [r["train_wall_s"] for r in results]
    wall = (
        f"train wall {min(walls):.0f}-{max(walls):.0f} s per seed (max {max(walls) / 60:.1f} min)"
        if walls
        else "no seed trained"
    )
    print(
        f"recurrent criterion met: {met}/{len(results)} seeds; {wall}; "
        f"scan {t_torch / t_scan:.2f}x torch's GRU"
    )


if __name__ == "__main__":
    main()
