"""Distillation into a memoryless pi(s): what BC alone, BC + GAIL and GAIL from scratch reach.

    python bench/distill_speed.py [--expert out/quick/expert.json] [--demos out/quick/bags/demos]
        [--budget 600000] [--scratch-budget 2680000] [--scratch-profile myopic]
        [--scratch-eval-every 250000] [--polish-profile polish | --no-polish] [--seeds 0 1 2]
        [--json F] [--save DIR]

With no arguments it uses the quick main job's expert and demos (``./run.sh`` writes them). For
each seed, in the same run:

* **default** (the quick main job's GAIL settings): the BC warm start, then GAIL for ``--budget``
  learner env steps, the checkpoint that ``select_checkpoint`` confirms exported (the start,
  BC alone, is always a candidate). Its start row *is* BC alone, so GAIL's contribution is the
  difference between the two.
* **from scratch**: GAIL with no warm start and no BC term (the thesis's Algorithm 3 as
  written), the ``--scratch-profile`` of ``gail.yaml`` (``myopic``: the default learner with
  large, decaying steps at gamma 0 and a discriminator that also reads the tiles; ``scratch``
  is the same at gamma 0.99 with the default discriminator), for ``--scratch-budget`` steps
  (the thesis's budget is 15M; 2.68M is 164 rollouts, 2,686,976 steps, so that with the
  polish's 19, 311,296, both stages fit in the goal of 3M), evaluated every
  ``--scratch-eval-every``. Both profiles stop at the first evaluation that meets the
  criterion and whose confirmation on fresh seeds (4 x the sample) meets it too, and export it
  (``stop_on_criterion``): the budget is a budget.
* **from scratch + polish**: the from-scratch export, fine-tuned by GAIL alone (profile
  ``--polish-profile``, ``init_policy``: the default learner at a rate of 3e-5 for 300k steps,
  no BC term, a discriminator that also reads the tiles). Its learner steps are those of both
  stages.

Every exported policy, BC alone included, is evaluated the same way: the memoryless criterion of
the task (mean >= c_i over 100 runs x 5,000 steps; imitation JS to the demos under their own
protocol <= 2 x the demos' split-half), the worst run, and the JS to the expert under the
evaluation protocol beside the expert's split-half and the tabular imitator's JS (the memoryless
bound of the same demos). "steps/wall to criterion" is when a periodic evaluation during
training first met it, "stopped" when one was confirmed. The last line summarises; every
figure is measured in this run. ``--save DIR`` also writes each seed's exports there
(``seed<S>_bc.json``, ``seed<S>_default.json``, ``seed<S>_scratch.json``,
``seed<S>_polish.json``, policy files), for
``bench/judgement_spread.py`` to tell how often each passes one judgement.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from functools import partial
from pathlib import Path

import numpy as np

from acrl_policy.policy_file import load_policy, save_policy
from acrl_sim.world import load_task_config
from gail_trainer.distill.demos import Demos, imitation_js, load_demos
from gail_trainer.distill.gail import train_gail
from gail_trainer.distill.tabular import tabular_imitator
from gail_trainer.pipeline.main_job import PROFILES
from gail_trainer.pipeline.profiles import ConfigError, config_dir, load_profile
from gail_trainer.report.evaluation import distilled_criterion, evaluate, occupancy_js, rollout
from gail_trainer.threads import set_threads


def judge(policy, task, demos: Demos, expert_states: np.ndarray) -> dict:
    """The memoryless criterion and the figures beside it, for any pi(s) (seeded)."""
    summary, ro = evaluate(policy, task, 100, 5000, seed=0, criterion=distilled_criterion(task))
    im = imitation_js(policy, task, demos, seed=1)
    return {
        "regions": {
            n: {"mean": round(r["mean"], 4), "worst": round(r["worst"], 4)}
            for n, r in summary["regions"].items()
        },
        "imitation_js": round(im["imitation_js"], 5),
        "js_limit": round(im["limit"], 5),
        "js_to_expert": round(occupancy_js(ro.states, expert_states, task.size), 5),
        "met": bool(summary["meets_criterion"] and im["meets_js"]),
    }


def train(
    overrides: list[str],
    task,
    tr,
    demos,
    expert_states,
    profile: str | None = None,
    export_to: Path | None = None,
    start_to: Path | None = None,
) -> tuple[dict, dict | None]:
    """Train with the quick main job's profile and settings (or the gail.yaml ``profile``) and
    ``overrides``; judge the export (and the start); write them to ``export_to`` and
    ``start_to`` (policy files) when given."""
    quick = PROFILES["quick"]
    name, settings = (quick["gail"], quick["gail_set"]) if profile is None else (profile, [])
    cfg = load_profile(config_dir() / "gail.yaml", name, [*settings, *overrides])
    t0 = time.monotonic()
    policy, rep, start_policy = train_gail(cfg, task, tr, progress=False, return_start=True)
    wall = time.monotonic() - t0
    for path, pol in ((export_to, policy), (start_to, start_policy)):
        if path is not None:
            save_policy(pol, path)
    out = {
        "overrides": overrides,
        "env_steps": rep["env_steps"],
        "wall_s": round(wall, 1),
        "bc": rep.get("bc"),
        "reached": rep["reached_criterion_at"],
        "stopped_at": rep.get("stopped_at"),
        "stop_checks": [
            {k: c[k] for k in ("env_steps", "evaluated_margin", "margin", "meets_criterion")}
            for c in rep.get("stop_checks", [])
        ],
        "exported_at": (rep["selected"] or {"env_steps": rep["env_steps"]})["env_steps"],
        **judge(policy, task, demos, expert_states),
    }
    start = None
    if cfg["bc_epochs"] > 0:  # the start row's weights are BC alone: judge them the same way
        start = {
            "bc_wall_s": rep["bc"]["wall_s"],
            **judge(start_policy, task, demos, expert_states),
        }
    return out, start


def row(label: str, r: dict, names: list[str]) -> str:
    fr = "  ".join(
        f"{n} {r['regions'][n]['mean']:.3f}/{r['regions'][n]['worst']:.3f}" for n in names
    )
    reached = r.get("reached")
    to = "-" if not reached else f"{reached['env_steps']:,} steps / {reached['wall_s']:.0f} s"
    return (
        f"  {label:<14} {fr}  imitation JS {r['imitation_js']:.5f} (limit {r['js_limit']:.5f})"
        f"  JS to expert {r['js_to_expert']:.5f}  {'met' if r['met'] else 'NOT met'}"
        + ("" if "reached" not in r else f"  to criterion: {to}")
        + ("" if "exported_at" not in r else f"  exported step {r['exported_at']:,}")
        + ("" if not r.get("stopped_at") else "  (stopped there: confirmed)")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--expert", default="out/quick/expert.json")
    ap.add_argument("--demos", nargs="+", default=["out/quick/bags/demos"])
    ap.add_argument("--budget", type=int, default=600_000)
    ap.add_argument("--scratch-budget", type=int, default=2_680_000)
    ap.add_argument("--scratch-profile", default="myopic", help="gail.yaml profile, no BC")
    ap.add_argument("--scratch-eval-every", type=int, default=250_000)
    ap.add_argument("--polish-profile", default="polish", help="gail.yaml profile (init_policy)")
    ap.add_argument("--no-polish", action="store_true", help="do not polish the scratch export")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--json", default=None, help="also write the results here")
    ap.add_argument("--save", default=None, help="also write every export to this directory")
    args = ap.parse_args()
    for p in [args.expert, *args.demos]:
        if not Path(p).exists():
            raise SystemExit(
                f"error: {p} does not exist (run ./run.sh first, or pass --expert/--demos)"
            )
    try:
        load_profile(config_dir() / "gail.yaml", args.scratch_profile, [])
    except ConfigError as exc:
        raise SystemExit(f"error: --scratch-profile: {exc}") from None
    try:
        load_profile(config_dir() / "gail.yaml", args.polish_profile, [])
    except ConfigError as exc:
        raise SystemExit(f"error: --polish-profile: {exc}") from None
    arms = ("bc", "default", "scratch", *(() if args.no_polish else ("polish",)))
    if args.save is not None:
        taken = [
            f"seed{s}_{arm}.json"
            for s in args.seeds
            for arm in arms
            if (Path(args.save) / f"seed{s}_{arm}.json").exists()
        ]
        if taken:
            raise SystemExit(f"error: --save {args.save} already holds {', '.join(taken)}")
        Path(args.save).mkdir(parents=True, exist_ok=True)
    set_threads(1)
    task = load_task_config(None)
    names = task.region_names
    expert = load_policy(args.expert, task=task)
    tr = load_demos(args.demos, task)
    demos = Demos(tr, task)
    ex_a = rollout(expert, task, 100, 5000, seed=0)
    ex_b = rollout(expert, task, 100, 5000, seed=1)
    split = occupancy_js(ex_a.states, ex_b.states, task.size)
    table = judge(tabular_imitator(demos.states, demos.actions, task), task, demos, ex_a.states)
    print(
        f"expert split-half JS (100 x 5000) {split:.5f}; "
        f"demos {demos.runs} runs x {demos.steps_per_run}"
    )
    print(row("tabular bound", table, names))
    run = partial(train, task=task, tr=tr, demos=demos, expert_states=ex_a.states)
    results = []
    scratch_dir = tempfile.TemporaryDirectory()  # the scratch exports to polish, unless --save
    for seed in args.seeds:
        save = {
            arm: None if args.save is None else Path(args.save) / f"seed{seed}_{arm}.json"
            for arm in arms
        }
        scratch_file = save["scratch"] or Path(scratch_dir.name) / f"seed{seed}_scratch.json"
        default, bc = run(
            [f"seed={seed}", f"total_steps={args.budget}"],
            export_to=save["default"],
            start_to=save["bc"],
        )
        scratch, _ = run(
            [
                f"seed={seed}",
                f"total_steps={args.scratch_budget}",
                "bc_epochs=0",
                "bc_anchor_updates=0",  # no demos in the actor's loss: GAIL alone
                f"eval_every={args.scratch_eval_every}",
            ],
            profile=args.scratch_profile,
            export_to=scratch_file,
        )
        result = {"seed": seed, "bc_alone": bc, "default": default, "scratch": scratch}
        if not args.no_polish:
            polish, _ = run(
                [f"seed={seed}", f"init_policy={scratch_file}"],
                profile=args.polish_profile,
                export_to=save["polish"],
            )
            polish["learner_steps"] = scratch["env_steps"] + polish["env_steps"]
            result["polish"] = polish
        results.append(result)
        print(f"seed {seed}: (mean/worst per region)")
        print(row("BC alone", bc, names) + f"  wall {bc['bc_wall_s']:.0f} s")
        print(row("BC + GAIL", default, names) + f"  wall {default['wall_s']:.0f} s")
        print(row("from scratch", scratch, names) + f"  wall {scratch['wall_s']:.0f} s", flush=True)
        if not args.no_polish:
            print(
                row("+ polish", polish, names) + f"  learner steps {polish['learner_steps']:,}"
                f"  wall {polish['wall_s']:.0f} s",
                flush=True,
            )
    scratch_dir.cleanup()
    if args.json:
        Path(args.json).write_text(
            json.dumps(
                {"expert_split_half_js": split, "tabular": table, "seeds": results}, indent=2
            )
        )
    n = len(results)

    def to(kind: str, key: str) -> str:
        return "/".join(
            "-" if not r[kind]["reached"] else f"{r[kind]['reached'][key]:,.0f}" for r in results
        )

    d_met = sum(r["default"]["met"] for r in results)
    s_met = sum(r["scratch"]["met"] for r in results)
    polished = ""
    if not args.no_polish:
        steps = "/".join(f"{r['polish']['learner_steps']:,}" for r in results)
        p_met = sum(r["polish"]["met"] for r in results)
        polished = f", {p_met}/{n} (from scratch + polish, learner steps {steps})"
    gain = sum(r["default"]["imitation_js"] < r["bc_alone"]["imitation_js"] for r in results)
    kept = sum(r["default"]["exported_at"] == 0 for r in results)
    print(
        f"memoryless criterion met: {d_met}/{n} seeds (default), {s_met}/{n} (from scratch)"
        f"{polished}, {sum(r['bc_alone']['met'] for r in results)}/{n} (BC alone); GAIL lowered "
        f"the imitation JS of its start in {gain}/{n} (exported the start in {kept}/{n}); "
        f"steps to criterion {to('default', 'env_steps')} "
        f"(default), {to('scratch', 'env_steps')} (from scratch); from scratch stopped at a "
        f"confirmed criterion at "
        + "/".join(
            f"{r['scratch']['stopped_at']:,}" if r["scratch"]["stopped_at"] else "-"
            for r in results
        )
        + "; wall "
        f"{'/'.join(str(round(r['default']['wall_s'])) for r in results)} s (default), "
        f"{'/'.join(str(round(r['scratch']['wall_s'])) for r in results)} s (from scratch)"
    )


if __name__ == "__main__":
    main()
