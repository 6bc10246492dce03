"""train_expert: the state-augmented A-CRL expert pi(s, lambda) with SB3 SAC (Algorithm 1).

Reads top to bottom: profile -> batched augmented environment -> SAC -> periodic evaluation under
the dual dynamics (stopping at the criterion if asked) -> export to the policy file format.

Speed: SB3's SAC on one environment is bound by one gradient update per env step (about 70
steps/s here). With ``num_envs`` agents stepped together by one numpy call, each update is
amortised over ``num_envs / gradient_steps`` transitions, the networks are small, and torch uses
the machine's 2 threads: the ``default`` profile meets the criterion in about a minute.

    train_expert --out out/expert.json [--profile default] [--set seed=1 --set total_steps=...]
        [--tensorboard out/tb/expert]

``--tensorboard DIR``: SB3's TensorBoard logger writes SB3's own scalars (``train/``,
``time/``) and every evaluation row of the CSV log as ``eval/<column>`` at its env step.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from stable_baselines3 import SAC
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger, configure

from acrl_policy.policy_file import Policy, make_metadata, save_policy
from acrl_sim.bag import BagError, read_bag
from acrl_sim.envs import RegionsVecEnv
from acrl_sim.world import ConfigError, TaskConfig, load_task_config
from gail_trainer.expert.relabel import fill_replay_buffer, relabel
from gail_trainer.pipeline.profiles import config_dir, content_hash, load_profile
from gail_trainer.report.evaluation import criterion_margin, evaluate, expert_criterion, log_columns
from gail_trainer.threads import set_threads


def torch_mlp_policy(
    kind: str,
    task: TaskConfig,
    arch: dict[str, Any],
    hidden: list[torch.nn.Linear],
    heads: dict[str, torch.nn.Linear],
    extra: dict[str, Any] | None = None,
    obs_dim: int | None = None,
) -> Policy:
    """A :class:`Policy` from torch layers: ``hidden.K.*`` and one ``NAME.*`` per head.
    ``obs_dim`` keeps only the first inputs of the first layer (an actor that ignores the rest).
    """
    weights: dict[str, np.ndarray] = {}

    def put(name: str, lin: torch.nn.Linear, cols: int | None = None) -> None:
        w = lin.weight.detach().cpu().numpy().astype(np.float64)
        weights[f"{name}.weight"] = w if cols is None else w[:, :cols]
        weights[f"{name}.bias"] = lin.bias.detach().cpu().numpy().astype(np.float64)

    for k, lin in enumerate(hidden):
        put(f"hidden.{k}", lin, obs_dim if k == 0 else None)
    for name, lin in heads.items():
        put(name, lin)
    arch = {**arch, "hidden": [lin.out_features for lin in hidden], "action_dim": 2}
    arch["obs_dim"] = obs_dim or hidden[0].in_features
    meta = make_metadata(
        kind,
        task.region_names,
        arch,
        task.size,
        task.augmentation.lambda_scale,
        {"task": task.to_dict(), **(extra or {})},
    )
    return Policy(meta, weights)


def sac_to_policy(
    model: SAC, task: TaskConfig, extra: dict[str, Any] | None = None, expert: bool = True
) -> Policy:
    """The SAC actor as a :class:`Policy` (numpy weights, same observation scaling)."""
    actor = model.policy.actor
    return torch_mlp_policy(
        "expert" if expert else "distilled",
        task,
        {"type": "squashed_gaussian_mlp", "activation": "relu"},
        [m for m in actor.latent_pi if isinstance(m, torch.nn.Linear)],
        {"mu": actor.mu, "log_std": actor.log_std},
        extra,
    )


def expert_env(cfg: dict[str, Any], task: TaskConfig) -> RegionsVecEnv:
    """The seeded vector env of the lambda-augmented task that profile ``cfg`` trains on."""
    env = RegionsVecEnv(
        cfg["num_envs"],
        task,
        augmented=True,
        seed=cfg["seed"],
        normalize_reward=cfg["normalize_reward"],
    )
    env.seed(cfg["seed"])
    return env


def make_sac(cfg: dict[str, Any], env) -> SAC:
    """SB3 SAC with a profile's settings (one update schedule for the expert and the baseline)."""
    model = SAC(
        "MlpPolicy",
        env,
        learning_rate=cfg["learning_rate"],
        buffer_size=cfg["buffer_size"],
        learning_starts=cfg["learning_starts"],
        batch_size=cfg["batch_size"],
        gamma=cfg["gamma"],
        train_freq=1,
        gradient_steps=cfg["gradient_steps"],
        policy_kwargs={"net_arch": list(cfg["net_arch"])},
        seed=cfg["seed"],
        device="cpu",
        verbose=0,
    )
    model.set_logger(quiet_logger())
    return model


def tensorboard_logger(folder: str | Path | None) -> Logger | None:
    """SB3's logger writing TensorBoard event files into ``folder`` (None: no logger)."""
    if folder is None:
        return None
    Path(folder).mkdir(parents=True, exist_ok=True)
    return configure(str(folder), ["tensorboard"])


def quiet_logger() -> Logger:
    """A logger that writes nothing: the one our models start with (left to itself, SB3 makes
    an empty ``/tmp/SB3-<time>`` folder on every ``learn()``)."""
    return Logger(folder=None, output_formats=[])


class EvalLog:
    """The periodic evaluations of a training run: kept in ``history`` and, given a path,
    written as CSV (header from the first row), flushed row by row.

    Given an SB3 ``tensorboard`` logger, each row's finite numeric values (booleans as 0/1) are
    also logged as ``eval/<column>`` at the row's ``step_key`` value, and the logger is dumped,
    so the event files hold what the CSV holds."""

    def __init__(
        self,
        path: str | Path | None,
        tensorboard: Logger | None = None,
        step_key: str = "env_steps",
    ) -> None:
        self.history: list[dict[str, Any]] = []
        self._file = open(path, "w", newline="") if path else None  # noqa: SIM115
        self._writer: csv.DictWriter | None = None
        self.tensorboard, self.step_key = tensorboard, step_key

    def append(self, row: dict[str, Any]) -> None:
        self.history.append(row)
        if self.tensorboard is not None:
            for key, value in row.items():
                numeric = isinstance(value, (bool, int, float, np.number))
                if key != self.step_key and numeric and np.isfinite(value):
                    self.tensorboard.record(f"eval/{key}", float(value))
            self.tensorboard.dump(int(row[self.step_key]))
        if self._file is None:
            return
        if self._writer is None:
            self._writer = csv.DictWriter(self._file, fieldnames=list(row))
            self._writer.writeheader()
        self._writer.writerow(row)
        self._file.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        if self.tensorboard is not None:
            self.tensorboard.close()


class EvalCallback(BaseCallback):
    """Evaluate every ``every`` transitions under the dual dynamics; log; stop at the criterion."""

    def __init__(
        self,
        cfg: dict[str, Any],
        task: TaskConfig,
        log_path: Path | None,
        t_start: float,
        progress,
        tensorboard: Logger | None = None,
    ) -> None:
        super().__init__()
        self.cfg, self.task, self.progress, self.t_start = cfg, task, progress, t_start
        self.next_eval = cfg["eval_every"]
        self.reached_at: dict[str, Any] | None = None
        self.reached_policy: Policy | None = None
        self.log = EvalLog(log_path, tensorboard)
        self.history = self.log.history

    def evaluate_now(self) -> tuple[dict[str, Any], Policy]:
        pol = sac_to_policy(self.model, self.task)
        summary, _ = evaluate(
            pol,
            self.task,
            self.cfg["eval_runs"],
            self.cfg["eval_steps"],
            seed=10_000 + len(self.history),
            deterministic=self.cfg["eval_deterministic"],
        )
        row: dict[str, Any] = {
            "env_steps": self.num_timesteps,
            "wall_s": round(time.monotonic() - self.t_start, 2),
            "updates": int(self.model._n_updates),
            "meets_criterion": summary["meets_criterion"],
            "margin": round(criterion_margin(summary), 4),
            **log_columns(summary),
        }
        self.log.append(row)
        return row, pol

    def _on_step(self) -> bool:
        if self.progress is not None:
            self.progress.update(self.training_env.num_envs)
        if self.num_timesteps < self.next_eval:
            return True
        self.next_eval += self.cfg["eval_every"]
        row, pol = self.evaluate_now()
        if self.progress is not None:
            worst = min(v for k, v in row.items() if k.endswith("_worst"))
            mean = min(v for k, v in row.items() if k.endswith("_mean"))
            self.progress.set_postfix(mean=f"{mean:.3f}", worst=f"{worst:.3f}")
        # the task's own criterion (mean >= c_i, worst >= c_i - 0.01), with a margin
        if row["margin"] >= self.cfg["stop_margin"] and self.reached_at is None:
            self.reached_at, self.reached_policy = row, pol
            if self.cfg["stop_on_criterion"]:
                return False
        return True

    def _on_training_end(self) -> None:
        self.log.close()


def train_expert(
    cfg: dict[str, Any],
    task: TaskConfig,
    out: str | Path | None = None,
    log_path: str | Path | None = None,
    show_progress: bool = True,
    bags: list[str | Path] | None = None,
    tensorboard: str | Path | None = None,
) -> tuple[Policy, dict[str, Any]]:
    """Train with profile ``cfg``; returns the exported policy and a training report.

    ``bags``: recorded transitions (any policy, any lambda) relabelled with fresh lambda fill
    the replay buffer before online training starts (see :mod:`gail_trainer.expert.relabel`).
    ``tensorboard``: a folder for SB3's TensorBoard logger (SB3's scalars and the evaluations).
    """
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    model = make_sac(cfg, expert_env(cfg, task))
    tb = tensorboard_logger(tensorboard)
    if tb is not None:
        model.set_logger(tb)
    prefilled = 0
    for path in bags or []:
        tr = read_bag(path, task.num_regions)
        data = relabel(
            tr, task, np.random.default_rng(cfg["seed"] + prefilled), cfg["normalize_reward"]
        )
        prefilled += fill_replay_buffer(model.replay_buffer, data)
    if prefilled:
        model.learning_starts = 0  # the buffer is already filled
    progress = None
    if show_progress:
        from tqdm import tqdm

        progress = tqdm(
            total=cfg["total_steps"],
            unit="step",
            desc="train_expert",
            dynamic_ncols=True,
            mininterval=1.0,
        )
    t0 = time.monotonic()
    cb = EvalCallback(cfg, task, Path(log_path) if log_path else None, t0, progress, tb)
    try:
        model.learn(cfg["total_steps"], callback=cb)
    finally:
        if progress is not None:
            progress.close()
    wall = time.monotonic() - t0
    report = {
        "algorithm": "SAC (stable-baselines3) on the lambda-augmented task, Algorithm 1",
        "config": cfg,
        "config_hash": content_hash(cfg, task.to_dict()),
        "env_steps": int(model.num_timesteps),
        "prefilled_transitions": prefilled,
        "bags": [str(b) for b in bags or []],
        "updates": int(model._n_updates),
        "wall_s": round(wall, 2),
        "env_steps_per_s": round(model.num_timesteps / wall, 1),
        "criterion": expert_criterion(task),
        "reached_criterion_at": cb.reached_at,
        "evaluations": cb.history,
    }
    exported = cb.reached_policy if cfg["export_reached"] else None
    report["exported"] = (
        f"the evaluation at {cb.reached_at['env_steps']} env steps (the first that met the "
        "criterion)"
        if exported is not None
        else f"the policy at the end of training ({int(model.num_timesteps)} env steps)"
    )
    report["exported_env_steps"] = (
        cb.reached_at["env_steps"] if exported is not None else int(model.num_timesteps)
    )
    policy = sac_to_policy(model, task, {"training": report})
    if exported is not None:
        policy = Policy(policy.metadata, exported.weights)
    if out is not None:
        save_policy(policy, out)
    return policy, report


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Train the A-CRL expert (SAC, Algorithm 1).")
    ap.add_argument("--out", required=True, help="policy file to write (.json, .npz beside it)")
    ap.add_argument("--profile", default="default", help="profile of the config file")
    ap.add_argument("--config", default=None, help="profiles YAML (default: expert.yaml)")
    ap.add_argument("--task-config", default=None, help="task YAML (default: thesis task)")
    ap.add_argument("--set", action="extend", nargs="+", default=[], metavar="KEY=VALUE")
    ap.add_argument("--log", default=None, help="training log CSV (default: beside --out)")
    ap.add_argument("--bag", action="append", default=[], help="prefill replay from a bag")
    ap.add_argument("--tensorboard", default=None, metavar="DIR", help="TensorBoard log folder")
    ap.add_argument("--no-progress", action="store_true")
    args = ap.parse_args(argv)
    out = Path(args.out)
    if out.suffix != ".json":
        sys.exit(f"train_expert: error: --out {out} must end in .json")
    try:
        task = load_task_config(args.task_config)
        cfg = load_profile(args.config or config_dir() / "expert.yaml", args.profile, args.set)
        for b in args.bag:  # check every bag before training
            read_bag(b, task.num_regions)
    except (ConfigError, BagError) as exc:
        sys.exit(f"train_expert: error: {exc}")
    log = Path(args.log) if args.log else out.with_suffix(".train.csv")
    out.parent.mkdir(parents=True, exist_ok=True)
    _, report = train_expert(
        cfg, task, out, log, not args.no_progress, args.bag, tensorboard=args.tensorboard
    )
    reached = report["reached_criterion_at"]
    print(
        f"trained {report['env_steps']} env steps, {report['updates']} updates in "
        f"{report['wall_s']:.1f} s ({report['env_steps_per_s']:.0f} env steps/s)"
    )
    if reached:
        print(f"criterion met at {reached['env_steps']} env steps, {reached['wall_s']:.1f} s")
    else:
        print("criterion not met by the last evaluation")
    last = report["evaluations"][-1] if report["evaluations"] else {}
    print(json.dumps(last))
    print(f"policy: {out}  log: {log}")
    sys.exit(0 if os.path.exists(out) else 1)


if __name__ == "__main__":
    main()
