"""How long a main-job profile will take on this machine: every stage's time, estimated from
a short run of the stage's own trainer with the profile's own settings, before the job starts.

    main_job --profile thesis            # prints the plan, then runs (the default for thesis)
    main_job --profile quick --eta only  # prints the plan and exits

Each probe builds what the stage builds (the same SAC, vector env, PPO learner, GRU, demo
writer, evaluation and live graph) and times only the steady part of it:

* SAC (expert and baseline): a few thousand transitions after ``learning_starts``;
* an evaluation of the profile's ``eval_runs`` runs, a few hundred steps long;
* the demo writer and reader on a small bag of the profile's run length;
* GAIL: a few PPO rollouts with the discriminator, one behavioural-cloning pass (when the
  profile has one) and one evaluation row (criterion plus the imitation JS at full size);
* the recurrent trainer: one epoch over the probe's runs, and its evaluation;
* a comparison of each learner with the expert (the figures, long trajectories), with short
  evaluations;
* the live graph: a few hundred lock-step steps, and its start-up.

:func:`plan` turns those unit costs into a time per stage by arithmetic alone; a stage that may
stop early (the expert at its criterion) is an upper bound. The main job writes the plan to
``eta.json`` and its summary puts it beside the measured wall times.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: transitions (or learner steps) a probe times at least
PROBE_STEPS = 2000
#: steps of the short evaluations in the comparison probes
COMPARE_PROBE_STEPS = 200


@dataclass(frozen=True)
class Estimate:
    stage: str
    budget: str  #: what the stage does, in its own units
    seconds: float
    upper_bound: bool = False  #: the stage may stop early


def _timed(fn, *args, **kwargs) -> tuple[Any, float]:
    t0 = time.monotonic()
    out = fn(*args, **kwargs)
    return out, time.monotonic() - t0


def _sac_seconds_per_step(cfg: dict[str, Any], env) -> tuple[float, Any]:
    """SAC with ``cfg`` on ``env``: seconds per transition once updates run."""
    from gail_trainer.expert.train_expert import make_sac

    model = make_sac(cfg, env)
    model.learn(cfg["learning_starts"] + cfg["num_envs"])  # the buffer is filled, untimed
    n = max(PROBE_STEPS, 50 * cfg["num_envs"])
    _, wall = _timed(model.learn, n, reset_num_timesteps=False)
    return wall / n, model


def measure(
    prof: dict[str, Any],
    expert_cfg: dict[str, Any],
    gail_cfg: dict[str, Any],
    rec_cfg: dict[str, Any],
    task,
    task_config: str | None = None,
) -> dict[str, float]:
    """The unit costs of ``prof``'s stages, in seconds, measured now (about a minute for the
    thesis profile's single-environment SAC, seconds for the batched profiles)."""
    import torch

    from acrl_policy.policy_file import save_policy
    from acrl_sim.bag import read_bag
    from gail_trainer.distill.bc import bc_warm_start
    from gail_trainer.distill.demos import Demos, evaluation_row
    from gail_trainer.distill.gail import train_gail
    from gail_trainer.distill.learner import DirectionVecEnv, make_ppo, ppo_to_policy
    from gail_trainer.distill.recurrent import train_recurrent
    from gail_trainer.expert.generate_demos import generate_demos
    from gail_trainer.expert.primal_dual import baseline_env
    from gail_trainer.expert.train_expert import expert_env, sac_to_policy
    from gail_trainer.pipeline.run_graph import run_graph
    from gail_trainer.report.compare import compare
    from gail_trainer.report.evaluation import evaluate
    from gail_trainer.threads import set_threads

    set_threads(expert_cfg["torch_threads"])
    torch.manual_seed(expert_cfg["seed"])
    cost: dict[str, float] = {}
    work = Path(tempfile.mkdtemp(prefix="acrl-eta-"))
    try:
        env = expert_env(expert_cfg, task)
        cost["sac_step"], model = _sac_seconds_per_step(expert_cfg, env)
        cost["baseline_step"], _ = _sac_seconds_per_step(expert_cfg, baseline_env(expert_cfg, task))
        expert = sac_to_policy(model, task)
        eval_probe = 500
        _, wall = _timed(evaluate, expert, task, prof["eval_runs"], eval_probe, seed=0)
        cost["eval_step"] = wall / eval_probe  # one step of eval_runs runs together

        runs = min(prof["demo_runs"], max(gail_cfg["js_runs"], rec_cfg["js_max_runs"]), 1000)
        bag_path = work / "demos"
        _, wall = _timed(generate_demos, expert, task, bag_path, runs, prof["demo_steps"])
        n = runs * prof["demo_steps"]
        cost["demo_write"] = wall / n
        tr, wall = _timed(read_bag, bag_path, task.num_regions)
        cost["demo_read"] = wall / n

        # GAIL: PPO rollouts with the discriminator, BC, one evaluation row
        rollout = gail_cfg["num_envs"] * gail_cfg["n_steps"]
        probe = {
            **gail_cfg,
            "total_steps": rollout * max(2, math.ceil(PROBE_STEPS / rollout)),
            "bc_epochs": 0,
            "eval_every": 10**12,
            "eval_runs": 1,
            "eval_steps": 1,
            "js_runs": 1,
        }
        _, rep = train_gail(probe, task, tr, progress=False)
        cost["gail_step"] = (rep["wall_s"] - rep["history"][0]["wall_s"]) / rep["env_steps"]
        demos = Demos(tr, task, gail_cfg["burn_in"])
        venv = DirectionVecEnv(
            gail_cfg["num_envs"],
            task,
            gail_cfg["directions"],
            gail_cfg["episode_steps"],
            demos,
            0.0,
            gail_cfg["seed"],
            observe_lambda=gail_cfg["critic_sees_lambda"],
        )
        ppo = make_ppo(gail_cfg, venv)
        _, wall = _timed(
            bc_warm_start,
            ppo,
            demos,
            gail_cfg["directions"],
            1,
            gail_cfg["bc_batch_size"],
            gail_cfg["bc_learning_rate"],
            gail_cfg["seed"],
        )
        cost["bc_sample"] = wall / len(demos)
        learner = ppo_to_policy(ppo, task, gail_cfg["directions"])
        g = gail_cfg
        _, cost["gail_eval"] = _timed(
            evaluation_row, learner, task, demos, g["eval_runs"], g["eval_steps"], g["js_runs"], 0
        )

        # the recurrent trainer: one epoch over the probe's runs, then its evaluation
        rprobe = {**rec_cfg, "epochs": 1, "eval_every_epochs": 1}
        recurrent, rep = train_recurrent(rprobe, task, tr, progress=False)
        epoch_wall = rep["history"][0]["wall_s"]
        cost["recurrent_run_epoch"] = epoch_wall / runs
        cost["recurrent_eval"] = max(rep["wall_s"] - epoch_wall, 0.0)

        # a comparison with the expert (figures, trajectories), short evaluations subtracted
        for name, policy in (("compare_gail", learner), ("compare_recurrent", recurrent)):
            _, wall = _timed(
                compare,
                expert,
                policy,
                task,
                work / name,
                demos,
                None,
                prof["eval_runs"],
                COMPARE_PROBE_STEPS,
            )
            cost[name] = max(wall - 3 * COMPARE_PROBE_STEPS * cost["eval_step"], 0.0)

        # the live graph: start-up and lock-step rate, a few hundred steps
        policy_file = work / "probe.json"
        save_policy(expert, policy_file)
        steps = 300
        run, wall = _timed(
            run_graph, policy_file, steps, task_config, log_dir=work / "logs", expect_kind="expert"
        )
        cost["graph_step"] = 1.0 / run.steps_per_s
        cost["graph_startup"] = max(wall - steps * cost["graph_step"], 0.0)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return cost


def stage_budgets(
    prof: dict[str, Any],
    expert_cfg: dict[str, Any],
    gail_cfg: dict[str, Any],
    rec_cfg: dict[str, Any],
) -> dict[str, str]:
    """What each stage of the main job does with ``prof``'s budgets, in its own units."""
    e, g, r = expert_cfg, gail_cfg, rec_cfg
    graph = f"{prof['graph_steps']:,} lock-step steps"
    stop = ", stops at the criterion" if e["stop_on_criterion"] else ""
    return {
        "expert": f"{e['total_steps']:,} SAC steps{stop}, "
        f"{e['total_steps'] // e['eval_every']} evaluations",
        "demos": f"{prof['demo_runs']:,} x {prof['demo_steps']:,} transitions",
        "evaluate_expert": f"{prof['eval_runs']} x {prof['eval_steps']:,} steps",
        "baseline": f"{prof['baseline_steps']:,} SAC steps, its evaluation",
        "graph_expert": graph,
        "gail": f"{g['bc_epochs']} BC passes, {g['total_steps']:,} learner steps, "
        f"{_gail_evaluations(g)} evaluations"
        + (
            f", {_confirmed(g)} checkpoints confirmed on {g['confirm_repeats']} seeds"
            if _confirmed(g)
            else ""
        ),
        "evaluate_distilled": "expert and pi(s), JS",
        "graph_distilled": graph,
        "bound": "tabular imitator, its evaluation",
        "recurrent": f"{r['epochs']} epochs over {_train_runs(prof, r):,} runs, "
        f"{math.ceil(r['epochs'] / r['eval_every_epochs'])} evaluations",
        "evaluate_recurrent": "expert and recurrent, JS",
        "graph_recurrent": graph,
    }


def _gail_evaluations(g: dict[str, Any]) -> int:
    return g["total_steps"] // g["eval_every"] + 1  # the start included


def _confirmed(g: dict[str, Any]) -> int:
    """How many checkpoints GAIL evaluates again to choose its export (``select_checkpoint``)."""
    if not g["keep_best"] or g["confirm_repeats"] <= 0:
        return 0
    return min(_gail_evaluations(g), 1 + g["confirm_top"])


def _train_runs(prof: dict[str, Any], rec_cfg: dict[str, Any]) -> int:
    return prof["demo_runs"] - max(1, round(rec_cfg["holdout"] * prof["demo_runs"]))


def plan(
    prof: dict[str, Any],
    expert_cfg: dict[str, Any],
    gail_cfg: dict[str, Any],
    rec_cfg: dict[str, Any],
    cost: dict[str, float],
) -> list[Estimate]:
    """The main job's stages, in order, with their estimated wall time from ``cost``."""
    e, g, r = expert_cfg, gail_cfg, rec_cfg
    transitions = prof["demo_runs"] * prof["demo_steps"]
    read = transitions * cost["demo_read"]
    evaluation = prof["eval_steps"] * cost["eval_step"]
    from gail_trainer.report.evaluation import BAG_CHECK_RUNS

    graph_check = prof["graph_steps"] * cost["eval_step"] * BAG_CHECK_RUNS / prof["eval_runs"]
    graph = cost["graph_startup"] + prof["graph_steps"] * cost["graph_step"] + graph_check
    seconds = {
        "expert": e["total_steps"] * cost["sac_step"]
        + e["total_steps"] // e["eval_every"] * e["eval_steps"] * cost["eval_step"],
        "demos": transitions * (cost["demo_write"] + cost["demo_read"]),
        "evaluate_expert": evaluation,
        "baseline": prof["baseline_steps"] * cost["baseline_step"] + evaluation,
        "graph_expert": graph,
        "gail": read
        + g["bc_epochs"] * transitions * cost["bc_sample"]
        + g["total_steps"] * cost["gail_step"]
        + (_gail_evaluations(g) + _confirmed(g) * g["confirm_repeats"]) * cost["gail_eval"],
        "evaluate_distilled": read + 3 * evaluation + cost["compare_gail"],
        "graph_distilled": graph,
        "bound": read + evaluation,
        "recurrent": read
        + r["epochs"] * _train_runs(prof, r) * cost["recurrent_run_epoch"]
        + math.ceil(r["epochs"] / r["eval_every_epochs"]) * cost["recurrent_eval"],
        "evaluate_recurrent": read + 3 * evaluation + cost["compare_recurrent"],
        "graph_recurrent": graph,
    }
    budgets = stage_budgets(prof, e, g, r)
    return [
        Estimate(name, budgets[name], sec, upper_bound=name == "expert" and e["stop_on_criterion"])
        for name, sec in seconds.items()
    ]


#: the main job runs the recurrent training (the first name) in a child process from the end of
#: the second on, beside every stage of the plan in between (``stages.Alongside``)
ALONGSIDE = ("recurrent", "demos")


def total_seconds(estimates: list[Estimate]) -> float:
    """The job's time: the stages' sum less the recurrent training's overlap with the stages it
    runs beside (one core each, as if neither slowed the other)."""
    name, after = ALONGSIDE
    names = [x.stage for x in estimates]
    sec = [x.seconds for x in estimates]
    if name not in names or after not in names:
        return sum(sec)
    beside = sum(sec[names.index(after) + 1 : names.index(name)])
    return sum(sec) - min(sec[names.index(name)], beside)


def duration(seconds: float) -> str:
    """``1 h 05 min``, ``4 min 10 s`` or ``12 s``."""
    s = int(round(seconds))
    if s >= 3600:
        return f"{s // 3600} h {s % 3600 // 60:02d} min"
    if s >= 60:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s} s"


def format_plan(profile: str, estimates: list[Estimate], probe_s: float) -> str:
    width = max(len(x.budget) for x in estimates)
    lines = [f"[eta] {profile} profile on this machine, measured by probes in {probe_s:.0f} s:"]
    for x in estimates:
        bound = " (at most)" if x.upper_bound else ""
        lines.append(f"  {x.stage:<19} {x.budget:<{width}}  {duration(x.seconds)}{bound}")
    lines.append(f"  {'total':<19} {'':<{width}}  {duration(total_seconds(estimates))}")
    return "\n".join(lines)


def to_json(
    estimates: list[Estimate], cost: dict[str, float], probe_s: float, config_hash: str
) -> dict[str, Any]:
    """``eta.json``: the plan, the measured unit costs, and the hash of the configs it is for."""
    return {
        "config_hash": config_hash,
        "probe_wall_s": round(probe_s, 2),
        "unit_costs_s": cost,
        "stages": {
            x.stage: {
                "budget": x.budget,
                "eta_s": round(x.seconds, 1),
                "upper_bound": x.upper_bound,
            }
            for x in estimates
        },
        "total_eta_s": round(total_seconds(estimates), 1),
    }
