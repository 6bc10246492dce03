"""The task job's ETA, from short probes on this machine before any stage runs. No ROS.

Each stage's time is a probe's rate times the profile's budget: SAC's transitions per second
(updates included) for the three learners, one evaluation run's step rate for the evaluations
and the DAgger runs, one GRU window's rate for the recurrent epochs (or one batch of the
integrator policy's head, for its epochs). Stages that run side by side (``workers`` > 1) share
the machine's cores evenly (:func:`side_by_side`), which is optimistic: three SAC learners on
two cores here ran at 0.58 of one alone, not 0.67. The expert's budget is a maximum (it stops at
its confirmed criterion); the baselines are counted at it (or at ``baseline_budget``, when the
three run side by side).
"""

from __future__ import annotations

import math
import os
import time
from typing import Any

import numpy as np
import torch

from acrl_sim.tasks.api import Task
from gail_trainer.expert.train_expert import make_sac
from gail_trainer.task_pipeline.envs import TaskVecEnv
from gail_trainer.threads import set_threads

#: transitions of the SAC probe (past its learning start) and steps of the evaluation probe
SAC_PROBE, EVAL_PROBE = 3072, 100


def _sac_rate(task: Task, cfg: dict[str, Any]) -> float:
    env = TaskVecEnv(task, cfg["num_envs"], "augmented", cfg["seed"], cfg["normalize_reward"])
    probe = {**cfg, "learning_starts": cfg["batch_size"], "buffer_size": 4 * SAC_PROBE}
    model = make_sac(probe, env)
    model.learn(cfg["batch_size"])  # fill past the learning start: the probe times updates
    t0 = time.perf_counter()
    model.learn(SAC_PROBE, reset_num_timesteps=False)
    return SAC_PROBE / (time.perf_counter() - t0)


def _eval_rate(task: Task, cfg: dict[str, Any]) -> float:
    """Batched evaluation steps per second (all runs of a step count as one)."""
    from gail_trainer.task_pipeline.evaluate import rollout
    from gail_trainer.task_pipeline.learners import policy_kind
    from gail_trainer.task_pipeline.policy import sac_policy

    env = TaskVecEnv(task, 2, "augmented", 0, True)
    pol = sac_policy(make_sac({**cfg, "learning_starts": 1}, env), task, policy_kind("expert"))
    t0 = time.perf_counter()
    rollout(pol, task, cfg["eval_runs"], EVAL_PROBE, seed=0)
    return EVAL_PROBE / (time.perf_counter() - t0)


def _gru_rate(task: Task, cfg: dict[str, Any]) -> float:
    from gail_trainer.task_pipeline.distill import GRUPolicyNet

    k, b, w = len(task.feature_names), cfg["recurrent_batch"], cfg["recurrent_chunk"]
    net = GRUPolicyNet(k, cfg["recurrent_hidden"], task.action_dim)
    opt = torch.optim.Adam(net.parameters())
    x = torch.zeros(w, b, k)
    t0 = time.perf_counter()
    pred, _ = net(x, torch.zeros(1, b, cfg["recurrent_hidden"]))
    opt.zero_grad()
    pred.pow(2).mean().backward()
    opt.step()
    return w * b / (time.perf_counter() - t0)


def _head_rate(task: Task, cfg: dict[str, Any]) -> float:
    """Pairs per second of the integrator policy's MLP head (one BC batch)."""
    from gail_trainer.task_pipeline.distill import _mlp

    k = len(task.feature_names) + task.num_constraints
    net = _mlp(k, list(cfg["integrator_hidden"]), task.action_dim)
    opt = torch.optim.Adam(net.parameters())
    x = torch.zeros(4096, k)
    t0 = time.perf_counter()
    for _ in range(4):
        opt.zero_grad()
        net(x).pow(2).mean().backward()
        opt.step()
    return 4 * 4096 / (time.perf_counter() - t0)


def side_by_side(costs: list[float], workers: int, cores: int | None = None) -> float:
    """The wall time of independent stages of one-core ``costs`` (seconds) in up to
    ``workers`` processes on ``cores`` cores: no less than their work over the cores in use,
    nor than the rounds of the longest stage at the speed a process gets."""
    cores = cores or os.cpu_count() or 1
    p = max(1, min(workers, len(costs)))
    speed = min(1.0, cores / p)
    return max(sum(costs) / min(p, cores), math.ceil(len(costs) / p) * max(costs) / speed)


def estimate(task: Task, cfg: dict[str, Any]) -> dict[str, Any]:
    """Seconds per stage (upper bounds) and the rates they come from."""
    set_threads(cfg["torch_threads"])
    sac, ev, gru = _sac_rate(task, cfg), _eval_rate(task, cfg), _gru_rate(task, cfg)
    run = task.spec.run_steps
    budget = cfg["baseline_budget"] or cfg["expert_budget"]
    evals = cfg["expert_budget"] // cfg["eval_every"]
    eval_s = run / ev
    demo_steps = cfg["demo_steps"] or run
    demo_pairs = cfg["demo_runs"] * demo_steps
    evaluation = 3 * eval_s + cfg["dagger_runs"] * demo_steps / ev / cfg["eval_runs"]
    head = _head_rate(task, cfg) if cfg["recurrent_memory"] == "integrator" else None
    if head is not None:
        rounds = cfg["integrator_rounds"] + 1
        recurrent = rounds * (cfg["integrator_epochs"] * demo_pairs / head + evaluation)
    else:
        evals = max(1, cfg["recurrent_epochs"] // cfg["recurrent_eval_every"])
        recurrent = cfg["recurrent_epochs"] * demo_pairs / gru + evals * evaluation
    side = 1 if cfg["workers"] > 1 else 2  # the two distillers
    expert = cfg["expert_budget"] / sac + 2 * evals * eval_s
    baseline = budget / sac + budget // cfg["eval_every"] * eval_s
    if cfg["baseline_budget"]:  # the three learners side by side
        learners = {"learners": side_by_side([expert, baseline, baseline], cfg["workers"])}
    elif cfg["workers"] > 1:  # the baselines beside the expert, paced by it (three processes)
        learners = {"learners": side_by_side([expert, baseline, baseline], 3)}
    else:
        learners = {"expert": expert, "baselines": side_by_side([baseline] * 2, cfg["workers"])}
    stages = {
        **learners,
        "evaluate": 5 * eval_s * cfg["final_runs"] / cfg["eval_runs"],
        "demos": demo_steps / ev * cfg["demo_runs"] / cfg["eval_runs"],
        # the memoryless learner beside the recurrent one; one after it, at the GRU's rate (an
        # MLP step costs less: an upper bound)
        "distillers": recurrent + (side - 1) * cfg["memoryless_epochs"] * demo_pairs / gru,
        "graph": 3 * (15.0 + cfg["graph_steps"] / 100.0) if cfg["graph_steps"] else 0.0,
    }
    return {
        "stages_s": {k: round(float(v), 1) for k, v in stages.items()},
        "total_s": round(float(np.sum(list(stages.values()))), 1),
        "rates": {
            "sac_transitions_per_s": round(sac, 1),
            "eval_steps_per_s": round(ev, 1),
            "gru_steps_per_s": round(gru, 1),
            **({} if head is None else {"head_pairs_per_s": round(head, 1)}),
        },
    }


def line(eta: dict[str, Any]) -> str:
    parts = ", ".join(f"{k} {v / 60:.1f}" for k, v in eta["stages_s"].items())
    # not an upper bound: stages side by side may get less of a core than their share
    return f"ETA about {eta['total_s'] / 60:.1f} min ({parts} min), from probes: {eta['rates']}"
