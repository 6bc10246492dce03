"""A task's live graph: the task sim, the dual updater and a task policy as three DDS processes,
recorded into a bag and checked step by step against the offline core.

    python -m gail_trainer.task_pipeline.graph --task diff_drive --policy out/diff_drive/expert.json
        --steps 3000 [--bag DIR] [--seed 0] [--state-topic /odom --action-topic /cmd_vel]

The check (:func:`check_run`) replays the recorded run through the task's own functions: every
recorded state follows from the one before and the recorded action by ``Task.step``, every
rewards array equals the task's rewards of that transition, every lambda equals Algorithm 2 on
the recorded rewards, and every action equals the policy's on the recorded state (and lambda,
for an expert; the memory advanced along the recorded states, for a recurrent policy).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy, PolicyFileError
from acrl_policy.task_policy import load_task_policy
from acrl_sim import interfaces as itf
from acrl_sim import task_messages as tm
from acrl_sim.launch import LaunchError, NodeProcess, graph_env, graph_key, wait_until
from acrl_sim.task_recorder import TaskRecorder, TaskRun, provenance, read_task_bag
from acrl_sim.tasks.api import Task, TaskError
from acrl_sim.tasks.registry import load_task
from dual_updater.dual import DualDynamics

#: what the check allows between a recorded and a recomputed state (the heading travels as a
#: quaternion, exact to a few ulp) and action
STATE_ATOL, ACTION_ATOL = 1e-9, 1e-6


def run_task_graph(
    task_name: str,
    policy_path: str | Path,
    steps: int,
    bag: str | Path,
    task_config: str | Path | None = None,
    seed: int = 0,
    state_topic: str | None = None,
    action_topic: str | None = None,
    log_dir: str | Path | None = None,
    timeout: float = 600.0,
    sim_params: dict[str, Any] | None = None,
    domain_id: int | None = None,
    extra_subscribers: int = 0,
    extra_followers: int = 0,
    authenticate: bool = True,
) -> dict[str, Any]:
    """Run the graph for ``steps`` steps, write the bag, return what it did (with every node's
    last ``/diagnostics`` counters). ``sim_params`` override the sim's parameters, e.g.
    ``{"mode": "fixed_rate", "rate_hz": 20.0}``: the check is then expected to fail, since a
    fixed-rate graph applies the latest action, not the one of each step. ``domain_id`` (default:
    a random one), ``extra_subscribers`` (their state and rewards readers) and
    ``extra_followers`` (the nodes, each with a :class:`~acrl_sim.start_gate.StartGate`) let
    other readers, a ``foxglove_bridge`` with ``task:=...`` for one, follow the run from its
    step 0. Step messages are authenticated with a key made for this graph
    (:func:`acrl_sim.launch.graph_key`) unless ``authenticate`` is off."""
    task = load_task(task_name, task_config)
    policy = load_task_policy(policy_path, task)
    default_state, default_action = tm.default_topics(task)
    state_topic, action_topic = state_topic or default_state, action_topic or default_action
    domain = domain_id if domain_id is not None else random.Random().randrange(1, 200)
    keys = tempfile.TemporaryDirectory(prefix="acrl_graph_")  # 0700
    key_file = graph_key(keys.name) if authenticate else None
    env = graph_env(domain, key_file=key_file)
    common: dict[str, Any] = {"task": task_name, "task_config": str(task_config or "")}
    if not authenticate:
        common["authenticate"] = False
    topics = {"state_topic": state_topic, "action_topic": action_topic}
    logs = Path(log_dir) if log_dir else None
    recorder = TaskRecorder(
        task, state_topic, action_topic, domain, key_file or "", authenticate=authenticate
    )
    procs: list[NodeProcess] = []
    t0 = time.monotonic()
    try:
        procs.append(
            NodeProcess(
                "dual_updater",
                "dual_updater_node",
                {**common, "save_state": False},
                env=env,
                log_path=logs / "dual.log" if logs else None,
            )
        )
        procs.append(
            NodeProcess(
                "acrl_policy",
                "task_policy_node",
                {**common, **topics, "policy": str(policy_path)},
                env=env,
                log_path=logs / "policy.log" if logs else None,
            )
        )
        procs.append(
            NodeProcess(
                "acrl_sim",
                "task_sim_node",
                {
                    **common,
                    **topics,
                    "seed": seed,
                    "max_steps": steps,
                    "wait_subscribers": 4 + extra_subscribers,
                    # the recorder, the policy, the dual updater (acrl_sim.start_gate)
                    "wait_ready_subscribers": 3 + extra_followers,
                    **(sim_params or {}),
                },
                env=env,
                log_path=logs / "sim.log" if logs else None,
            )
        )

        def finished() -> bool:
            if any(p.poll() not in (None, 0) for p in procs):
                return True
            return (
                recorder.count(state_topic) >= steps + 1
                and recorder.count(itf.CONSTRAINT_REWARDS_TOPIC) >= steps
                and recorder.count(itf.LAMBDA_TOPIC) >= steps + 1
            )

        wait_until(finished, timeout, poll=0.05)
        wall = time.monotonic() - t0
        bad = [(p.name, p.poll()) for p in procs if p.poll() not in (None, 0)]
        if bad:
            tail = procs[[p.name for p in procs].index(bad[0][0])].log_tail(5)
            raise LaunchError(f"{bad[0][0]} exited with {bad[0][1]}: {tail}")
        if recorder.count(state_topic) < steps + 1:
            raise LaunchError(
                f"the graph made {recorder.count(state_topic) - 1} of {steps} steps "
                f"in {timeout:.0f} s"
            )
        time.sleep(1.2)  # the last messages and each node's final /diagnostics
        recorder.write_bag(bag, provenance(task, policy.kind, policy.sha256))
    finally:
        for p in procs:
            p.stop()
        recorder.close()
        keys.cleanup()
    run = read_task_bag(bag, task, steps)
    return {
        "steps": steps,
        "wall_s": round(wall, 2),
        "steps_per_s": round(steps / wall, 1),
        "bag": str(bag),
        "topics": [state_topic, action_topic],
        "diagnostics": dict(recorder.diagnostics),
        "authenticated": authenticate,
        "rejected": dict(recorder.rejected),
        "check": check_run(run, task, policy, seed),
        **figures(run, task),
    }


def check_run(run: TaskRun, task: Task, policy: Policy, seed: int) -> dict[str, Any]:
    """The recorded run against the task's functions, step by step (see the module)."""
    s, a = run.states, run.actions
    start = task.reset(np.random.default_rng(seed), 1)[0]
    s2 = task.step(s[:-1], task.clip_actions(a))
    r = task.constraint_rewards(s[:-1], a, s2)
    dual = DualDynamics(task.dual_requirements, task.spec.eta, task.spec.epoch)
    lam = np.empty_like(run.lambdas)
    memory = policy.initial_memory(1)
    acts = np.empty_like(a)
    for t in range(len(a)):
        lam[t] = dual.lambdas
        acts[t] = policy.act(
            task.features(s[t : t + 1]),
            lam[t : t + 1] if policy.is_expert else None,
            None,
            True,
            memory=memory,
        )[0]
        dual.step(run.rewards[t])
    out = {
        "start_error": float(np.abs(s[0] - start).max()),
        "state_error": float(np.abs(s2 - s[1:]).max()),
        "reward_mismatches": int((r != run.rewards).any(axis=1).sum()),
        "lambda_error": float(np.abs(lam - run.lambdas).max()),
        "action_error": float(np.abs(acts - a).max()),
    }
    out["exact"] = bool(
        out["start_error"] <= STATE_ATOL
        and out["state_error"] <= STATE_ATOL
        and out["reward_mismatches"] == 0
        and out["lambda_error"] <= 1e-12
        and out["action_error"] <= ACTION_ATOL
    )
    return out


def figures(run: TaskRun, task: Task) -> dict[str, Any]:
    """The run's average of each requirement and of the objective."""
    r0 = task.objective_reward(run.states[:-1], run.actions, run.states[1:])
    return {
        "fractions": dict(
            zip(task.constraint_names, run.rewards.mean(axis=0).tolist(), strict=True)
        ),
        "objective": float(r0.mean()),
    }


def within_sampling_error(graph: dict[str, Any], summary: dict[str, Any]) -> dict[str, float]:
    """z-scores of the graph run's averages against the spread of the evaluation's runs."""
    z = {}
    for name, value in graph["fractions"].items():
        per = np.asarray(summary["regions"][name]["per_run"])
        z[name] = round(float((value - per.mean()) / max(per.std(), 1e-9)), 3)
    per = np.asarray(summary["objective"]["per_run"])
    z["objective"] = round(float((graph["objective"] - per.mean()) / max(per.std(), 1e-9)), 3)
    return z


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Run a task's live graph, record it, check it.")
    ap.add_argument("--task", required=True)
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--policy", required=True)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--bag", required=True, help="bag folder to write (must not exist)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--state-topic", default=None)
    ap.add_argument("--action-topic", default=None)
    args = ap.parse_args(argv)
    if Path(args.bag).exists():
        sys.exit(f"task_graph: error: {args.bag} exists (nothing overwritten)")
    try:
        out = run_task_graph(
            args.task,
            args.policy,
            args.steps,
            args.bag,
            args.task_config,
            args.seed,
            args.state_topic,
            args.action_topic,
        )
    except (TaskError, PolicyFileError, LaunchError) as exc:
        print(f"task_graph: error: {exc}", file=sys.stderr)
        sys.exit(2)
    print(json.dumps(out, indent=1))
    sys.exit(0 if out["check"]["exact"] else 1)


if __name__ == "__main__":
    main()
