"""evaluate: a policy file under the dual dynamics -> JSON summary + the thesis's figures.

    evaluate --policy out/expert.json --out-dir out/eval_expert [--runs 100 --steps 5000]

Writes ``evaluation.json`` (per region: mean over runs of the time fraction, worst run, lambda
statistics, whether the criterion holds), ``running_fraction.csv`` (mean and worst running
fraction over time), and the figures: action field (fig. 5 for an expert at lambda = (7, 0),
(0, 7), (7, 7); fig. 9 for a distilled policy), lambda traces of one run (fig. 6) and the
running time fraction over all runs (fig. 7 / fig. 11). Inputs are checked before anything is
written; a bad one exits non-zero with a one-line error.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy, PolicyFileError, load_policy
from acrl_sim.world import ConfigError, TaskConfig, load_task_config
from gail_trainer.report import figures
from gail_trainer.report.evaluation import Rollout, criterion_text, evaluate, memory_probe, rollout

FIG5_LAMBDAS = [(7.0, 0.0), (0.0, 7.0), (7.0, 7.0)]


def write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def write_report(
    policy: Policy, task: TaskConfig, summary: dict, ro: Rollout, out_dir: Path, label: str
) -> dict[str, Any]:
    """Summary JSON, running-fraction CSV and figures of one evaluation; returns the summary
    as written (with its files, and a recurrent policy's memory probe)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files: dict[str, str] = {}
    running = ro.running_fractions()
    cols = []
    for i in range(task.num_regions):
        cols += [running[:, :, i].mean(axis=1), running[:, :, i].min(axis=1)]
    header = ",".join(f"{n}_{k}" for n in task.region_names for k in ("mean", "worst"))
    np.savetxt(
        out_dir / "running_fraction.csv",
        np.stack(cols, axis=1),
        delimiter=",",
        header=header,
        comments="",
        fmt="%.5f",
    )
    files["running_fraction"] = "running_fraction.csv"
    if policy.is_expert:
        lam_sets = [lam for lam in FIG5_LAMBDAS if len(lam) == task.num_regions] or [
            tuple([7.0] * task.num_regions)
        ]
        figures.action_field(
            policy,
            task,
            out_dir / "action_field.png",
            lam_sets,
            title=f"{label}: expert action field pi(s, lambda) (thesis fig. 5)",
        )
        files["action_field"] = "action_field.png"
    elif policy.is_recurrent:
        probe = memory_probe(policy, task, steps=ro.rewards.shape[0])
        summary = {**summary, "memory_probe": {k: v for k, v in probe.items() if k != "trace"}}
        figures.memory_probe(probe, task, out_dir / "memory_probe.png")
        files["memory_probe"] = "memory_probe.png"
        one = rollout(policy, task, 1, 5 * ro.rewards.shape[0], seed=7, starts=[[5.0, 5.0]])
        figures.trajectories(
            {label: one.states[:, 0, :]},
            task,
            out_dir / "trajectory.png",
            f"{label}: one trajectory from (5, 5)",
        )
        files["trajectory"] = "trajectory.png"
    else:
        figures.action_field(
            policy,
            task,
            out_dir / "action_field.png",
            title=f"{label}: action field pi(s) (thesis fig. 9)",
        )
        files["action_field"] = "action_field.png"
    figures.lambda_traces(ro.lambdas[:, 0, :], task, out_dir / "lambda_traces.png")
    files["lambda_traces"] = "lambda_traces.png"
    fig_no = 7 if policy.is_expert else 11
    figures.constraint_satisfaction(
        running,
        task,
        out_dir / "constraint_satisfaction.png",
        f"{label}: running time fraction, {ro.rewards.shape[1]} runs x "
        f"{ro.rewards.shape[0]} steps (thesis fig. {fig_no})",
    )
    files["constraint_satisfaction"] = "constraint_satisfaction.png"
    summary = {**summary, "policy": policy.path, "kind": policy.kind, "files": files}
    write_json(out_dir / "evaluation.json", summary)
    return summary


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Evaluate a policy file under Algorithm 2.")
    ap.add_argument("--policy", required=True)
    ap.add_argument("--out-dir", required=True)
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--runs", type=int, default=100)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--deterministic", action="store_true")
    ap.add_argument("--label", default=None)
    args = ap.parse_args(argv)
    if args.runs < 1 or args.steps < 1:
        sys.exit("evaluate: error: --runs and --steps must be >= 1")
    try:
        task = load_task_config(args.task_config)
        policy = load_policy(args.policy, task=task)
    except (ConfigError, PolicyFileError) as exc:
        sys.exit(f"evaluate: error: {exc}")
    summary, ro = evaluate(policy, task, args.runs, args.steps, args.seed, args.deterministic)
    out_dir = Path(args.out_dir)
    written = write_report(policy, task, summary, ro, out_dir, args.label or policy.kind)
    for name, r in summary["regions"].items():
        print(
            f"{name:>6}: mean {r['mean']:.4f}  worst {r['worst']:.4f}  "
            f"final lambda mean {r['lambda_final_mean']:.3f} max {r['lambda_final_max']:.3f}"
        )
    met = "met" if summary["meets_criterion"] else "NOT met"
    print(f"criterion ({criterion_text(summary['criterion'])}): {met}")
    if "memory_probe" in written:
        r2 = ", ".join(f"{n} {r['r2']:.3f}" for n, r in written["memory_probe"]["regions"].items())
        print(f"memory probe: R^2 of a linear readout of the hidden state onto lambda: {r2}")
    print(f"summary and figures: {out_dir}")


if __name__ == "__main__":
    main()
