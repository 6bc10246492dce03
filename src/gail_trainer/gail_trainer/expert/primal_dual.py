"""The primal-dual baseline (thesis figs. 2-3): SAC on the plain state s, lambda online.

The agent cannot see lambda. While it trains, one lambda shared by all agents follows the dual
dynamics on the batch-mean constraint rewards, lambda <- [lambda - eta (mean r - c)]_+, and
the reward is r_lambda with the current lambda. Its final policy is fixed, so at execution it
cannot switch between the regions as lambda moves: the thesis's motivation for augmenting the
state. It is evaluated exactly like the expert (lambda tracked for reporting).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3.common.vec_env import VecEnvWrapper

from acrl_policy.policy_file import Policy, save_policy
from acrl_sim.envs import RegionsVecEnv
from acrl_sim.world import TaskConfig
from dual_updater.dual import DualDynamics
from gail_trainer.expert.train_expert import make_sac, sac_to_policy, tensorboard_logger
from gail_trainer.pipeline.profiles import content_hash
from gail_trainer.threads import set_threads


class PrimalDualVecEnv(VecEnvWrapper):
    """Rewards r_lambda with one lambda updated online by Algorithm 2 on the batch mean."""

    def __init__(self, venv: RegionsVecEnv, task: TaskConfig) -> None:
        super().__init__(venv)
        self.task = task
        self.dual = DualDynamics(task.requirements, task.dual.eta, task.dual.epoch)
        self.trace: list[np.ndarray] = []

    def reset(self) -> np.ndarray:
        return self.venv.reset()

    def step_wait(self):
        obs, _, dones, infos = self.venv.step_wait()
        r = np.stack([info["constraint_rewards"] for info in infos])
        lam = self.dual.lambdas.copy()
        rewards = self.venv.world.lagrangian_rewards(r, lam)
        self.dual.step(r.mean(axis=0))
        self.trace.append(lam)
        return obs, rewards.astype(np.float32), dones, infos


def baseline_env(cfg: dict[str, Any], task: TaskConfig) -> PrimalDualVecEnv:
    """The seeded vector env of the baseline: s alone, lambda updated online."""
    venv = RegionsVecEnv(cfg["num_envs"], task, augmented=False, seed=cfg["seed"])
    venv.seed(cfg["seed"])
    return PrimalDualVecEnv(venv, task)


def train_primal_dual(
    cfg: dict[str, Any],
    task: TaskConfig,
    total_steps: int,
    out: str | Path | None = None,
    log_path: str | Path | None = None,
    tensorboard: str | Path | None = None,
) -> tuple[Policy, dict[str, Any]]:
    """Train the baseline with the expert profile's SAC settings; returns policy and report.
    ``tensorboard``: a folder for SB3's TensorBoard logger (SB3's own scalars)."""
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    env = baseline_env(cfg, task)
    model = make_sac(cfg, env)
    tb = tensorboard_logger(tensorboard)
    if tb is not None:
        model.set_logger(tb)
    t0 = time.monotonic()
    model.learn(total_steps)
    if tb is not None:
        tb.close()
    trace = np.array(env.trace)
    if log_path is not None:
        header = ",".join(f"lambda_{n}" for n in task.region_names)
        np.savetxt(log_path, trace, delimiter=",", header=header, comments="", fmt="%.4f")
    report = {
        "algorithm": "primal-dual SAC on s (lambda online during training, not observed)",
        "config": cfg,
        "total_steps": total_steps,
        "config_hash": content_hash(cfg, total_steps, task.to_dict()),
        "wall_s": round(time.monotonic() - t0, 2),
        "lambda_final": trace[-1].tolist() if len(trace) else [],
    }
    policy = sac_to_policy(model, task, {"task": task.to_dict(), "training": report}, expert=False)
    if out is not None:
        save_policy(policy, out)
    return policy, report
