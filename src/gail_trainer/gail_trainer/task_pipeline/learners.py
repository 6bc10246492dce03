"""The three SAC learners of a task, at one budget. No ROS.

* ``expert``: A-CRL (Algorithm 1), SAC on ``(features(s), lambda)`` with the Lagrangian reward,
  lambda drawn per episode; evaluated under Algorithm 2 every ``eval_every`` transitions and,
  exported at the evaluation that meets the per-run criterion by ``stop_margin``, whose
  confirmation on fresh seeds meets it too, and that has the best objective of those. With
  ``stop_on_criterion`` training stops once ``patience`` evaluations have passed without a
  confirmed gain of more than ``patience_delta`` (relative) in the objective (at the first
  confirmed one for a task without an objective, as the thesis pipeline's expert): a policy that
  meets the requirements by giving up the objective is not where to stop.
* ``primal_dual``: the SAC-Lagrangian baseline, SAC on ``features(s)`` with one multiplier
  updated online by Algorithm 2 on the batch's constraint rewards (logged per step).
* ``unconstrained``: SAC on r_0 alone, the yardstick of what the requirements cost.

The budget of the last two is the expert's transitions (``budget`` in :func:`train`).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.callbacks import BaseCallback

from acrl_policy.policy_file import Policy
from acrl_sim.tasks.api import Task
from gail_trainer.expert.train_expert import EvalLog, make_sac, tensorboard_logger
from gail_trainer.pipeline.profiles import content_hash
from gail_trainer.task_pipeline import pace
from gail_trainer.task_pipeline.envs import PrimalDualVecEnv, TaskVecEnv
from gail_trainer.task_pipeline.evaluate import evaluate, log_row
from gail_trainer.task_pipeline.policy import sac_policy
from gail_trainer.threads import set_threads

LEARNERS = ("expert", "primal_dual", "unconstrained")
#: the seed offset of an evaluation during training, and of its confirmation
EVAL_SEED, CONFIRM_SEED = 10_000, 20_000


def policy_kind(learner: str) -> str:
    return "expert" if learner == "expert" else "distilled"


def judged_as(learner: str) -> str:
    """How a learner's evaluation is judged: the expert and the baseline per run (the claim
    under test), the unconstrained learner by nothing."""
    return "unconstrained" if learner == "unconstrained" else "expert"


class TaskEvalCallback(BaseCallback):
    """Evaluate every ``eval_every`` transitions; log; stop at a confirmed criterion."""

    def __init__(self, cfg: dict[str, Any], task: Task, learner: str, log: EvalLog) -> None:
        super().__init__()
        self.cfg, self.task, self.learner, self.log = cfg, task, learner, log
        self.next_eval = cfg["eval_every"]
        self.t0 = time.monotonic()
        self.reached: dict[str, Any] | None = None
        self.reached_policy: Policy | None = None
        self.since_best = 0
        self.reference: float | None = None  #: the objective patience counts gains from

    def _evaluate(self, seed: int) -> tuple[dict[str, Any], Policy]:
        pol = sac_policy(self.model, self.task, policy_kind(self.learner))
        summary, _ = evaluate(
            pol, self.task, judged_as(self.learner), self.cfg["eval_runs"], seed=seed
        )
        return summary, pol

    def _on_step(self) -> bool:
        if self.num_timesteps < self.next_eval:
            return True
        self.next_eval += self.cfg["eval_every"]
        summary, pol = self._evaluate(EVAL_SEED + len(self.log.history))
        row: dict[str, Any] = {
            "env_steps": self.num_timesteps,
            "wall_s": round(time.monotonic() - self.t0, 2),
            "margin": summary.get("margin", float("nan")),
            "confirmed": False,
            **log_row(summary),
        }
        if self.learner == "expert" and summary["margin"] >= self.cfg["stop_margin"]:
            confirm, _ = self._evaluate(CONFIRM_SEED + len(self.log.history))
            row["confirmed"] = bool(confirm["meets_criterion"])
        self.log.append(row)
        obj = row["objective_mean"]
        if row["confirmed"] and (self.reached is None or obj > self.reached["objective_mean"]):
            self.reached, self.reached_policy = row, pol
        # patience counts evaluations since the last gain of more than patience_delta
        # (relative) over the objective of the one before it
        gain = self.cfg["patience_delta"] * abs(self.reference or 0.0)
        if row["confirmed"] and (self.reference is None or obj > self.reference + gain):
            self.reference, self.since_best = obj, 0
        elif self.reference is not None:
            self.since_best += 1
        patience = self.cfg["patience"] if self.task.has_objective else 0
        return not (self.cfg["stop_on_criterion"] and self.reached and self.since_best >= patience)

    def _on_training_end(self) -> None:
        self.log.close()


def train(
    task: Task,
    cfg: dict[str, Any],
    learner: str,
    budget: int | None,
    out: str | Path | None = None,
    log_path: str | Path | None = None,
    tensorboard: str | Path | None = None,
    pace_file: str | Path | None = None,
) -> tuple[Policy, dict[str, Any]]:
    """Train ``learner`` for at most ``budget`` transitions; the policy and a report.

    With ``pace_file`` the expert writes its progress there, and a baseline given no
    ``budget`` trains beside it at its budget (:mod:`pace`)."""
    if learner not in LEARNERS:
        raise ValueError(f"learner {learner!r}: one of {', '.join(LEARNERS)}")
    lead = learner == "expert"
    if budget is None and (pace_file is None or lead):
        raise ValueError("a budget, or for a baseline a pace file to follow the expert's")
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    mode = {"expert": "augmented", "unconstrained": "objective", "primal_dual": "plain"}[learner]
    venv = TaskVecEnv(task, cfg["num_envs"], mode, cfg["seed"], cfg["normalize_reward"])
    venv.seed(cfg["seed"])
    env = PrimalDualVecEnv(venv, cfg["normalize_reward"]) if learner == "primal_dual" else venv
    model = make_sac(cfg, env)
    tb = tensorboard_logger(tensorboard)
    if tb is not None:
        model.set_logger(tb)
    log = EvalLog(log_path, tb)
    cb = TaskEvalCallback(cfg, task, learner, log)
    callbacks: list[BaseCallback] = [cb]
    if pace_file is not None:
        pacer = pace.Lead if lead else pace.Follow
        callbacks.append(pacer(Path(pace_file)))
    t0 = time.monotonic()
    try:
        model.learn(budget or cfg["expert_budget"], callback=callbacks)
    except pace.Stopped as stop:  # at the expert's count: as learn(budget) would have ended
        budget = stop.env_steps
        for c in callbacks:
            c.on_training_end()
    except BaseException as exc:
        if pace_file is not None and lead:
            pace.write(Path(pace_file), abort=f"{type(exc).__name__}: {exc}")
        raise
    wall = time.monotonic() - t0
    budget = budget or int(model.num_timesteps)  # a follower whose expert used its whole budget
    exported = cb.reached_policy
    report: dict[str, Any] = {
        "learner": learner,
        "task": task.name,
        "config": cfg,
        "config_hash": content_hash(cfg, learner, budget, task.to_dict()),
        "budget": budget,
        "env_steps": int(model.num_timesteps),
        "wall_s": round(wall, 2),
        "env_steps_per_s": round(model.num_timesteps / wall, 1),
        "reached_criterion_at": cb.reached,
        "exported_env_steps": cb.reached["env_steps"] if cb.reached else int(model.num_timesteps),
        "evaluations": log.history,
    }
    if learner == "primal_dual":
        trace = np.array(env.trace)
        report["multiplier_final"] = trace[-1].tolist() if len(trace) else []
        if log_path is not None:
            names = ",".join(f"lambda_{n}" for n in task.constraint_names)
            every = max(1, len(trace) // 2000)
            np.savetxt(
                Path(log_path).with_suffix(".multiplier.csv"),
                trace[::every],
                delimiter=",",
                header=names,
                comments="",
                fmt="%.4f",
            )
    policy = sac_policy(model, task, policy_kind(learner), {"training": report})
    if exported is not None:
        policy = Policy(policy.metadata, exported.weights)
    if out is not None:
        from acrl_policy.policy_file import save_policy

        save_policy(policy, out)
    return policy, report
