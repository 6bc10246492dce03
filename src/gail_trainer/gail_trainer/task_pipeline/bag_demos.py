"""A task's lambda-free policy distilled from recorded bags: the runs of an expert's live graph
(``task_pipeline.graph``, or a real robot's driver recorded by ``TaskRecorder``). No ROS
runtime: the bags are read by rosbags.

Each bag is one run from its step 0 (``read_task_bag``: every step's state, action, constraint
rewards and lambda, checked step by step). Its task (the bag's ``acrl.task`` custom data) must be
the task given, and its policy an expert. The demos are then what the task pipeline's own
demos are: the task's features of every state, the action taken, lambda, and the expert's mean
action at that state and lambda (its label, lambda clipped to the trained range). The
distillers of :mod:`gail_trainer.task_pipeline.distill` train on them, with DAgger rounds on
the task's simulator, and stop at the criterion, confirmed on fresh seeds.

    python -m gail_trainer.task_pipeline.bag_demos --task diff_drive --expert EXPERT.json \\
        --bags BAG [BAG ...] --kind recurrent --out POLICY.json [--profile P] [--set K=V ...]

A bad task, bag, expert or setting is one line on stderr and exit 2; an existing ``--out`` is
refused (nothing is overwritten).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy, PolicyFileError, save_policy
from acrl_policy.task_policy import load_task_policy
from acrl_sim.task_recorder import TaskBagError, read_task_bag
from acrl_sim.tasks.api import Task, TaskError
from acrl_sim.tasks.registry import load_task
from acrl_sim.world import ConfigError
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.task_pipeline import distill, integrator
from gail_trainer.task_pipeline.evaluate import TaskRollout


def demos_from_bags(task: Task, expert: Policy, paths: list[Path]) -> TaskRollout:
    """The runs of ``paths`` as demos ``(T, R, ...)``; :class:`TaskBagError` names the bag
    that is not a run of ``task`` by an expert, or whose length differs from the first's."""
    if not expert.is_expert:
        raise TaskBagError(f"{expert.path}: not an expert policy (kind {expert.kind})")
    want = json.dumps(task.to_dict(), sort_keys=True)
    runs = []
    for p in paths:
        run = read_task_bag(p, task)
        made = run.custom.get("acrl.task")
        if made is not None and made != want:
            raise TaskBagError(f"{p}: recorded for another task config ({made[:120]})")
        if run.custom.get("acrl.policy_kind", "expert") != "expert":
            raise TaskBagError(f"{p}: recorded with a {run.custom['acrl.policy_kind']} policy")
        if runs and len(run.actions) != len(runs[0].actions):
            raise TaskBagError(
                f"{p}: {len(run.actions)} steps, the first bag {len(runs[0].actions)}"
            )
        runs.append(run)
    states = np.stack([r.states for r in runs], axis=1)  # (T+1, R, d)
    actions = np.stack([r.actions for r in runs], axis=1)
    lambdas = np.stack([r.lambdas for r in runs], axis=1)
    rewards = np.stack([r.rewards for r in runs], axis=1)
    steps, n = actions.shape[:2]
    flat = states[:-1].reshape(-1, task.state_dim)
    features = task.features(flat)
    lam = np.minimum(lambdas.reshape(flat.shape[0], -1), task.spec.lambda_max)
    labels = expert.act(features, lam, None, True)
    objective = task.objective_reward(
        flat, actions.reshape(flat.shape[0], -1), states[1:].reshape(flat.shape)
    )
    return TaskRollout(
        rewards.astype(np.float32),
        objective.reshape(steps, n),
        lambdas.astype(np.float32),
        states.astype(np.float32),
        actions.astype(np.float32),
        features.reshape(steps, n, -1).astype(np.float32),
        labels.reshape(steps, n, -1).astype(np.float32),
    )


def train(
    task: Task, expert: Policy, paths: list[Path], kind: str, cfg: dict[str, Any]
) -> tuple[Policy, dict[str, Any]]:
    """The ``kind`` distiller (``recurrent`` or ``memoryless``) on the bags' demos."""
    demo = demos_from_bags(task, expert, paths)
    ref = distill.reference(expert, task, cfg["demo_runs"], demo.actions.shape[0])
    policy, report = integrator.trainer(kind, cfg)(task, demo, cfg, expert, ref)
    policy.metadata["demos"] = {
        "bags": [str(p) for p in paths],
        "runs": int(demo.actions.shape[1]),
        "steps": int(demo.actions.shape[0]),
    }
    return policy, report


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", required=True, help="NAME or module:Class")
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--expert", required=True, help="the expert that drove the recorded runs")
    ap.add_argument("--bags", required=True, nargs="+", help="bag folders, one run each")
    ap.add_argument("--kind", choices=("recurrent", "memoryless"), default="recurrent")
    ap.add_argument("--out", required=True, help="policy file to write (must not exist)")
    ap.add_argument("--profile", default="default", help="a task-pipeline profile")
    ap.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    out = Path(args.out)
    try:
        if out.exists():
            raise ConfigError(f"{out}: exists (nothing is overwritten)")
        task = load_task(args.task, args.task_config)
        cfg = load_profile(config_dir() / "task_pipeline.yaml", args.profile, args.set)
        integrator.trainer(args.kind, cfg)  # a distiller the profile does not name: here
        expert = load_task_policy(args.expert, task)
        policy, report = train(task, expert, [Path(b) for b in args.bags], args.kind, cfg)
    except (ConfigError, TaskError, TaskBagError, PolicyFileError, OSError) as exc:
        print(f"bag_demos: error: {exc}", file=sys.stderr)
        sys.exit(2)
    save_policy(policy, out)
    last = report["epochs"][-1]
    print(
        f"{args.kind} from {len(args.bags)} bag(s): {len(report['epochs'])} epochs in "
        f"{report['wall_s']:.0f} s, margin {last.get('margin', float('nan')):+.4f}, "
        f"confirmed {last.get('confirmed')} -> {out}"
    )


if __name__ == "__main__":
    main()
