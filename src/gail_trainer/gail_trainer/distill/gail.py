"""GAIL (thesis Algorithm 3): distil expert demonstrations into a plain policy pi(s). No ROS.

This module is the loop, top to bottom: :func:`train_gail` builds the learner and the
discriminator, warm-starts the actor by behavioural cloning, then runs SB3 PPO rollouts
rewarded by the discriminator; between rollouts, :class:`GailCallback` updates D, takes the BC
anchor steps, averages the weights, evaluates under Algorithm 2 and decides the stop; the
chosen checkpoint is exported in the policy file format. Its parts have their own modules:
:mod:`~gail_trainer.distill.learner` (the environment, the policies, the natural step, PPO,
the weights), :mod:`~gail_trainer.distill.discriminator` (inputs, loss, training, reward),
:mod:`~gail_trainer.distill.bc`, :mod:`~gail_trainer.distill.schedules` (rates, discounts,
config checks) and :mod:`~gail_trainer.distill.checkpoints` (stop and selection).

**Policy class.** The expert acts on (s, lambda); pi(s) cannot see lambda, so at one position the
expert heads for either region depending on lambda: its action distribution given s alone is
multimodal. A memoryless stochastic policy reproduces the expert's state-action occupancy when
pi(a|s) = rho_E(s, a) / rho_E(s) (the stationary distribution of the induced chain is rho_E(s)),
and that is all the time-in-region constraints depend on; but a Gaussian cannot represent a
two-headed pi(a|s), it averages the heads into "stay between the regions". The learner is
therefore a **categorical distribution over K direction bins** (``directions``, default 16),
with the angle uniform within the chosen bin: any distribution over directions up to the bin
width, multimodal included. This is ``categorical_direction_mlp`` in the policy file.

**Features.** The time in a region is set by the rare choices that leave it, at the disc edges,
and the stationary occupancy amplifies small errors there: an MLP on (x, y) with a better
held-out NLL than the tabular imitator still missed the occupancy. The default learner is
therefore local: its logits are linear in a **tile coding** of the position (``tilings`` grids
of ``tile_cells`` cells a side, each shifted; ``position_tiles`` in the policy file), which
puts a tile boundary every 0.1 and generalises across the shifted grids. BC
on it is a convex fit; its held-out NLL is reported beside the tabular imitator's on the same
split (every ``HOLDOUT``-th demo run held out). ``tilings: 0`` is the MLP learner.

**The discriminator** (what it sees, the reward forms): :mod:`~gail_trainer.distill.discriminator`.

**Against drift.** D's learner side holds the pairs of the last ``disc_replay`` rollouts (a
smoother estimate of the learner's occupancy than one rollout), and ``bc_anchor_updates`` BC
minibatch steps after every rollout keep the actor where the demos put it unless D's reward
consistently says otherwise.

**Occupancy.** Demonstrations start at lambda = 0 from uniform positions, so their first steps hold
the expert's calibration transient; ``burn_in`` drops that many steps of every demo run. The
learner's episodes start from a demonstrated state with probability ``reset_from_demos``
(so it practises where the expert spends its time) and uniformly otherwise (so it also knows
the way in from anywhere, as evaluation starts uniformly).

**Options beyond the thesis.** ``disc_sees_lambda``: D(s, a, lambda) with lambda from the dual
dynamics of the learner's own run (Algorithm 2 on its r_i; the demos record the expert's).
Matching the occupancy of (s, a, lambda) asks for the expert's *timing*: a learner that
lingers in one region drives the other lambda beyond anything the expert shows.
``disc_sees_time``: D(s, a, t / run length), the step of the run (the demos' and the learner's
episode's, which must then be the same steps): the learner must match each phase of a run, not
only their sum. ``critic_sees_lambda``: the value network also sees lambda (the actor still
sees s only: :class:`PositionActorPolicy`), since the reward depends on it.

**Training controls.** ``gamma_knots`` (:func:`discount_at`) changes the discount during
training; ``rollout_stats`` logs the learner's time and D's reward per region per rollout to
TensorBoard; ``average_from`` evaluates and exports a moving average of the actor's weights
instead of the last learner. With ``stop_on_criterion`` training ends at the first evaluation
that meets the criterion and whose confirmation on the confirming seeds meets it too, both by
a ``stop_margin``; that checkpoint is exported and ``total_steps`` is a budget. An evaluation
sits between an update and the next rollout, so its row's ``env_steps`` are the steps its
weights have trained on. ``init_policy`` (profile ``polish``) starts from a distilled pi(s)
file's actor in place of BC. What each achieves, measured: ``docs/distillation.md`` and
``docs/experiments`` (``bench/distill_speed.py``, ``bench/occupancy_bound.py``,
``bench/judgement_spread.py``).
"""

from __future__ import annotations

import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from acrl_policy.policy_file import Policy
from acrl_sim.bag import Transitions
from acrl_sim.world import TaskConfig
from gail_trainer.distill.bc import bc_inputs, bc_warm_start
from gail_trainer.distill.checkpoints import confirm, meets_with_margin, select_checkpoint
from gail_trainer.distill.demos import Demos, evaluation_row
from gail_trainer.distill.discriminator import (
    Discriminator,
    direction_alignment,
    disc_inputs,
    expert_inputs,
    make_reward_fn,
    train_discriminator,
)
from gail_trainer.distill.learner import (
    DirectionVecEnv,
    TileNaturalStep,
    actor_parameters,
    init_actor_weights,
    make_ppo,
    ppo_to_policy,
    set_actor_weights,
    tile_visits,
)
from gail_trainer.distill.schedules import check_config, discount_at
from gail_trainer.expert.train_expert import EvalLog, tensorboard_logger
from gail_trainer.threads import set_threads


class GailCallback(BaseCallback):
    """Between PPO rollouts: train D on the recent rollouts' pairs vs the expert's, take the BC
    term's steps (if any); evaluate every ``eval_every`` env steps and the last weights
    (criterion of the distilled policy, JS to the demos); log; ``stop_on_criterion``: end
    training at the first evaluation that meets it, confirmed."""

    def __init__(self, cfg, task, demos, disc, log_path, t_start, progress, tb=None) -> None:
        super().__init__()
        self.cfg, self.task, self.demos, self.disc = cfg, task, demos, disc
        self.progress, self.t_start = progress, t_start
        self.lambda_scale = demos.lambda_scale if cfg["disc_sees_lambda"] else None
        self.expert = expert_inputs(demos, cfg)
        self.opt = torch.optim.Adam(disc.parameters(), lr=cfg["disc_learning_rate"])
        self.gen = torch.Generator().manual_seed(cfg["seed"])
        # the learner's pairs of the last disc_replay rollouts, D's learner side
        self.replay: deque[torch.Tensor] = deque(maxlen=max(1, cfg["disc_replay"]))
        self.anchor = None
        self.split_half_js = float("nan")  # the matched yardstick, from the first evaluation
        self.next_eval = cfg["eval_every"]
        self.reached_at: dict[str, Any] | None = None
        self.last_disc = {"disc_loss": float("nan"), "disc_accuracy": float("nan")}
        # every evaluated checkpoint (the start first): (row, the exported weights)
        self.checkpoints: list[tuple[dict[str, Any], dict[str, np.ndarray]]] = []
        # stop_on_criterion: the confirmations of evaluations that met it, and the one that held
        self.stop_checks: list[dict[str, Any]] = []
        self.stopped: dict[str, Any] | None = None
        self.average: dict[str, np.ndarray] | None = None  # the actor's averaged weights
        self.log = EvalLog(log_path, tb)
        self.history = self.log.history
        self.discount = discount_at(cfg)

    def _on_rollout_start(self) -> None:
        # SB3 discounts with both: the truncation bootstrap and the buffer's GAE
        self.model.gamma = self.model.rollout_buffer.gamma = self.discount(self.num_timesteps)
        # here, not at the rollout's end, the weights have trained on every step collected
        if self.num_timesteps >= self.next_eval:
            self.next_eval += self.cfg["eval_every"]
            self.evaluate_now()

    def _on_step(self) -> bool:
        if self.progress is not None:
            self.progress.update(self.training_env.num_envs)
        return self.stopped is None  # SB3 ends training before it trains on this rollout

    def _on_rollout_end(self) -> None:
        obs, act, lam, steps = self.training_env.take_samples()
        lam = lam if self.lambda_scale else None
        act = act if self.cfg["disc_sees_action"] else None
        steps = steps if self.cfg["disc_sees_time"] else None
        self.replay.append(
            disc_inputs(obs, act, lam, self.lambda_scale or 1.0, steps, self.demos.steps_per_run)
        )
        self.last_disc = train_discriminator(
            self.disc,
            self.opt,
            self.expert,
            torch.cat(list(self.replay)),
            self.cfg["disc_updates"],
            self.cfg["disc_batch_size"],
            self.cfg["grad_penalty"],
            self.gen,
        )
        if isinstance(self.model.policy.optimizer, TileNaturalStep):
            self.model.policy.optimizer.set_visits(tile_visits(self.model))
        stats = self.training_env.rollout_stats()
        for key, value in {**self.last_disc, **stats}.items():  # dumped by PPO after this rollout
            self.logger.record(f"gail/{key}", value)
        if self.anchor is not None:
            self.logger.record("gail/bc_anchor_nll", self.anchor_step())
        if 0 < self.cfg["average_from"] <= self.num_timesteps:
            self.update_average()

    def start_anchor(self, model: PPO) -> None:
        """BC steps between rollouts (``bc_anchor_updates`` > 0), on the demos BC fitted: the
        adversarial updates then move the actor only where D's reward says so consistently,
        instead of diffusing it (GAIL with a BC term)."""
        if self.cfg["bc_anchor_updates"] <= 0:
            return
        log_prob, target, held = bc_inputs(model, self.demos, self.cfg["directions"])
        rows = torch.as_tensor(np.flatnonzero(~held))
        opt = torch.optim.Adam(actor_parameters(model), lr=self.cfg["learning_rate"])
        self.anchor = (log_prob, target, rows, opt)

    def anchor_step(self) -> float:
        log_prob, target, rows, opt = self.anchor
        losses = []
        for _ in range(self.cfg["bc_anchor_updates"]):
            idx = rows[torch.randint(len(rows), (self.cfg["bc_batch_size"],), generator=self.gen)]
            loss = -log_prob(idx, target[idx]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses.append(float(loss.detach()))
        return float(np.mean(losses))

    def update_average(self) -> None:
        """One step of the exponential moving average of the actor's weights (``average_decay``
        per rollout), from ``average_from`` learner steps on."""
        w = ppo_to_policy(self.model, self.task, self.cfg["directions"]).weights
        if self.average is None:
            self.average = {k: v.copy() for k, v in w.items()}
            return
        beta = self.cfg["average_decay"]
        for k, v in w.items():
            self.average[k] = beta * self.average[k] + (1.0 - beta) * v

    def policy(self, model: PPO) -> Policy:
        """What is evaluated and exported: the learner, or the average of its weights once
        there is one."""
        policy = ppo_to_policy(model, self.task, self.cfg["directions"])
        return policy if self.average is None else Policy(policy.metadata, dict(self.average))

    def evaluate_now(self, model: PPO | None = None, env_steps: int | None = None):
        """Evaluate the current learner (or ``model`` before training); keep its weights."""
        model = model or self.model
        policy = self.policy(model)
        c = self.cfg
        row = evaluation_row(
            policy,
            self.task,
            self.demos,
            c["eval_runs"],
            c["eval_steps"],
            c["js_runs"],
            10_000 + len(self.history),
        )
        self.split_half_js = row["demo_split_half_js"]
        row = {
            "env_steps": self.num_timesteps if env_steps is None else env_steps,
            "wall_s": round(time.monotonic() - self.t_start, 2),
            **{k: round(v, 4) for k, v in self.last_disc.items()},
            **row,
            **{
                k: round(v, 4)
                for k, v in direction_alignment(self.disc, policy, self.demos, c).items()
            },
        }
        self.log.append(row)
        if self.progress is not None:
            fr = " ".join(
                f"{n} {row[f'{n}_mean']:.3f}/{row[f'{n}_worst']:.3f}"
                for n in self.task.region_names
            )
            self.progress.set_postfix_str(f"{fr} JS {row['js_to_demos']:.4f}")
        if row["meets_criterion"] and self.reached_at is None:
            self.reached_at = {"env_steps": row["env_steps"], "wall_s": row["wall_s"]}
        self.checkpoints.append((row, policy.weights))
        if c["stop_on_criterion"] and meets_with_margin(row, c["stop_margin"]):
            self.check_stop(policy)
        return row

    def check_stop(self, policy: Policy) -> None:
        """``stop_on_criterion``: the evaluation just made met the criterion with a margin of
        ``stop_margin``; stop there when its confirmation (:func:`confirm`, fresh seeds) does
        too, else go on training."""
        i = len(self.checkpoints) - 1
        row = self.checkpoints[i][0]
        check = {"checkpoint": i, "env_steps": row["env_steps"], "evaluated_margin": row["margin"]}
        if self.cfg["confirm_repeats"] > 0:
            check |= confirm(self.cfg, self.task, self.demos, policy)
        else:
            check |= row
        self.stop_checks.append(check)
        if meets_with_margin(check, self.cfg["stop_margin"]):
            self.stopped = check

    def _on_training_end(self) -> None:
        if self.stopped is None and self.checkpoints[-1][0]["env_steps"] != self.num_timesteps:
            self.evaluate_now()  # the last weights too, as the recurrent trainer's last epoch
        self.log.close()


def train_gail(
    cfg: dict[str, Any],
    task: TaskConfig,
    tr: Transitions,
    log_path: Path | None = None,
    progress: bool = True,
    tensorboard: str | Path | None = None,
    return_start: bool = False,
):
    """Distil the demonstrations ``tr`` with GAIL; return the policy and a training report
    (``return_start``: and the policy GAIL started from, BC alone when there is a warm start).
    ``tensorboard``: a folder for SB3's TensorBoard logger (PPO's scalars, ``gail/disc_loss``
    and ``gail/disc_accuracy`` per rollout, and every evaluation row as ``eval/<column>``)."""
    check_config(cfg, tr)
    init = init_actor_weights(cfg, task)
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    t_start = time.monotonic()
    k = cfg["directions"]
    demos = Demos(tr, task, cfg["burn_in"])
    env = DirectionVecEnv(
        cfg["num_envs"],
        task,
        k,
        cfg["episode_steps"],
        demos,
        cfg["reset_from_demos"],
        cfg["seed"],
        observe_lambda=cfg["critic_sees_lambda"],
    )
    env.seed(cfg["seed"])
    model = make_ppo(cfg, env)
    tb = tensorboard_logger(tensorboard)
    if tb is not None:
        model.set_logger(tb)
    disc = Discriminator(
        expert_inputs(demos, cfg).numpy(),
        list(cfg["disc_net_arch"]),
        cfg["normalize_inputs"],
        {"tilings": cfg["disc_tilings"], "cells": cfg["disc_tile_cells"]}
        if cfg["disc_tilings"] > 0
        else None,
    )
    env.reward_fn = make_reward_fn(
        disc,
        cfg["reward_form"],
        demos.lambda_scale if cfg["disc_sees_lambda"] else None,
        cfg["disc_sees_action"],
        demos.steps_per_run if cfg["disc_sees_time"] else None,
    )
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(
            total=cfg["total_steps"], unit="step", unit_scale=True, desc="gail", mininterval=1.0
        )
    cb = GailCallback(cfg, task, demos, disc, log_path, t_start, bar, tb)
    report: dict[str, Any] = {"demo_transitions": len(demos), "demo_runs": demos.runs}
    if init is not None:  # a policy file's actor in place of the BC warm start
        set_actor_weights(model, init[0])
        report["init_policy"] = {"path": str(cfg["init_policy"]), "sha256": init[1]}
    elif cfg["bc_epochs"] > 0:
        t_bc = time.monotonic()
        report["bc"] = bc_warm_start(
            model,
            demos,
            k,
            cfg["bc_epochs"],
            cfg["bc_batch_size"],
            cfg["bc_learning_rate"],
            cfg["seed"],
            task,
        )
        report["bc"]["wall_s"] = round(time.monotonic() - t_bc, 2)
    report["start"] = cb.evaluate_now(model, env_steps=0)  # after the warm start, if any
    cb.start_anchor(model)
    start = ppo_to_policy(model, task, k) if return_start else None
    model.learn(cfg["total_steps"], callback=cb)
    if bar is not None:
        bar.close()
    last = cb.policy(model)  # the average, if there is one
    chosen, selected, confirmation = last.weights, None, []
    env_steps = int(model.num_timesteps)
    if cb.stopped is not None:  # the checkpoint that met the criterion, confirmed
        selected, confirmation = cb.stopped, cb.stop_checks
        chosen = cb.checkpoints[selected["checkpoint"]][1]
        env_steps = selected["env_steps"]  # SB3 stepped the learners once more, not trained
    elif cfg["keep_best"] and cb.checkpoints:
        i, confirmation = select_checkpoint(cfg, task, demos, cb.checkpoints, last.metadata)
        selected = next((r for r in confirmation if r["checkpoint"] == i), cb.checkpoints[i][0])
        chosen = cb.checkpoints[i][1]
    policy = ppo_to_policy(
        model,
        task,
        k,
        {
            "training": {
                "algorithm": "GAIL (SB3 PPO learner, torch discriminator)",
                "config": cfg,
                "env_steps": env_steps,
                "demo_transitions": len(demos),
                "demo_sha256": tr.custom_data.get("acrl.policy_sha256", ""),
                "selected": selected,
                "bc": report.get("bc"),
                "init_policy": report.get("init_policy"),
            }
        },
    )
    policy = Policy(policy.metadata, chosen)
    report.update(
        {
            "env_steps": env_steps,
            "wall_s": round(time.monotonic() - t_start, 2),
            "demo_split_half_js": cb.split_half_js,
            "reached_criterion_at": cb.reached_at,
            "stopped_at": None if cb.stopped is None else cb.stopped["env_steps"],
            "stop_checks": cb.stop_checks,
            "selected": selected,
            "confirmation": confirmation,
            "history": cb.history,
        }
    )
    return (policy, report, start) if return_start else (policy, report)
