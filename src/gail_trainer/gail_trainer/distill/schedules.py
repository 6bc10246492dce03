"""GAIL's schedules (the learning rate and the discount over learner steps) and the profile
checks that its types cannot express. No ROS."""

from __future__ import annotations

from typing import Any

import numpy as np

from acrl_sim.bag import Transitions
from acrl_sim.world import ConfigError


def knots(cfg: dict[str, Any], key: str, start_key: str, what: str, rule: str, valid) -> tuple:
    """``cfg[key]``, a list of ``[step, what]`` pairs, as ``(steps, values)`` arrays with
    ``(0, cfg[start_key])`` first. Malformed, steps not increasing from 0, or values that
    ``valid`` (of the array) refuses: one :class:`ConfigError` naming ``key`` and the ``rule``."""
    pairs = cfg[key]
    try:
        steps = np.array([0.0, *(float(s) for s, _ in pairs)])
        values = np.array([float(cfg[start_key]), *(float(v) for _, v in pairs)])
    except (TypeError, ValueError):
        raise ConfigError(f"{key} {pairs!r}: expected a list of [step, {what}] pairs") from None
    if np.any(np.diff(steps) <= 0) or not valid(values):
        raise ConfigError(f"{key} {pairs!r}: steps must increase from 0 and {rule}")
    return steps, values


def learning_rate_schedule(cfg: dict[str, Any]):
    """PPO's learning rate: ``learning_rate`` throughout, or with ``lr_knots`` (``[[step, rate],
    ...]``, steps increasing) log-linear from ``learning_rate`` at step 0 through each knot's
    rate at its learner step, then held at the last: large steps to learn from nothing, then
    smaller ones where the adversarial fixed point is stable. (SB3 calls it with the progress
    remaining, 1 -> 0, of ``total_steps``; the learner step is recovered from it exactly, by
    rounding, so a step's rate does not depend on the budget. Unrounded, it differed in the
    last bit at a third of the rollouts between budgets of 3M and 4M; the float32 steps did
    not see that difference.) A malformed knot list is a :class:`ConfigError`."""
    if not cfg["lr_knots"]:
        return cfg["learning_rate"]
    positive = lambda r: np.all(np.isfinite(r) & (r > 0))  # noqa: E731
    steps, rates = knots(cfg, "lr_knots", "learning_rate", "rate", "rates be > 0", positive)
    log_rates, total = np.log(rates), float(cfg["total_steps"])

    def rate(remaining: float) -> float:
        step = round((1.0 - remaining) * total)
        return float(np.exp(np.interp(step, steps, log_rates)))

    return rate


def discount_at(cfg: dict[str, Any]):
    """The discount of the rollout that starts at a learner step: ``gamma``, then from each of
    ``gamma_knots`` (``[[step, gamma], ...]``, steps increasing) its gamma, held to the next.
    ``gamma: 0`` first makes the learner myopic: its advantage is D's logit less its mean at
    the position, so it matches the expert's directions where it goes, whatever the occupancy
    (the state's part of the log density ratio is the same for every action there); a later
    knot lets it correct the occupancy. A malformed knot list is a :class:`ConfigError`."""
    unit = lambda g: np.all((g >= 0) & (g <= 1))  # noqa: E731
    steps, gammas = knots(cfg, "gamma_knots", "gamma", "gamma", "each gamma be in [0, 1]", unit)

    def gamma(step: int) -> float:
        return float(gammas[np.searchsorted(steps, step, side="right") - 1])

    return gamma


def check_config(cfg: dict[str, Any], tr: Transitions | None = None) -> None:
    """What a profile cannot say by its types alone, as a :class:`ConfigError`: the rate
    schedule, the natural actor step only for an actor linear in its tiles, a critic that
    sees lambda only without tiles, a discriminator that sees the step of the run only where
    the learner's episodes and the demos' runs are the same steps (from step 0, no demo
    resets, no burn-in, ``episode_steps`` = the demos' run length), the confirmation's
    counts and the stop margin."""
    learning_rate_schedule(cfg)
    discount_at(cfg)
    if cfg["actor_step"] not in ("adam", "natural"):
        raise ConfigError(f"actor_step {cfg['actor_step']!r}: expected adam or natural")
    if cfg["actor_step"] == "natural" and (cfg["tilings"] <= 0 or cfg["actor_net_arch"]):
        raise ConfigError(
            "actor_step natural: the actor must be linear in its tiles (tilings > 0, "
            f"actor_net_arch []), not tilings {cfg['tilings']}, {cfg['actor_net_arch']}"
        )
    if cfg["tilings"] > 0 and cfg["critic_sees_lambda"]:
        raise ConfigError(
            f"critic_sees_lambda: the critic reads the tiles of the position only (tilings "
            f"{cfg['tilings']}); set tilings 0 for a critic that also sees lambda"
        )
    for key in ("confirm_top", "confirm_repeats"):
        if cfg[key] < 0:
            raise ConfigError(f"{key}: {cfg[key]} is negative (0 turns the confirmation off)")
    if cfg["stop_margin"] < 0:
        raise ConfigError(f"stop_margin: {cfg['stop_margin']} is negative (0: the criterion)")
    if not cfg["disc_sees_time"]:
        return
    run = None if tr is None or len(tr.step) == 0 else int(tr.step.max()) + 1
    if cfg["burn_in"] or cfg["reset_from_demos"] or run not in (None, cfg["episode_steps"]):
        raise ConfigError(
            f"disc_sees_time: the learner's episodes must be the demos' runs (episode_steps "
            f"{cfg['episode_steps']} against runs of {run}, reset_from_demos "
            f"{cfg['reset_from_demos']}, burn_in {cfg['burn_in']}; need equal, 0, 0)"
        )
