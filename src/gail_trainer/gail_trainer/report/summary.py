"""The main job's report: ``summary.json`` from the stages' JSON outputs, and ``report.md``.

Every number in the report is read from a stage's own JSON file (evaluation.json,
comparison.json, graph_*.json, the policy files' training metadata, the stage markers), so the
report and the stages cannot disagree.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from gail_trainer.report.evaluate import write_json
from gail_trainer.report.evaluation import criterion_text

#: (figure, file relative to the output folder, caption) in the thesis's chapter-3 order.
FIGURES = [
    ("fig. 5", "eval_expert/action_field.png", "A-CRL expert action field pi(s, lambda)"),
    ("fig. 6", "eval_expert/lambda_traces.png", "dual variables along one expert run"),
    ("fig. 7", "eval_expert/constraint_satisfaction.png", "expert constraint satisfaction"),
    ("expert", "eval_expert/training_curve.png", "the expert's evaluations during training"),
    ("fig. 8", "eval_distilled/demo_occupancy.png", "occupancy of the expert demonstrations"),
    ("fig. 9", "eval_distilled/action_field.png", "distilled action field pi(s)"),
    ("fig. 10", "eval_distilled/trajectories.png", "one long trajectory of each policy"),
    ("fig. 11", "eval_distilled/constraint_satisfaction.png", "distilled constraint satisfaction"),
    (
        "per run",
        "per_run_fractions.png",
        "in expectation versus per run: every run of every policy",
    ),
    (
        "recurrent",
        "eval_recurrent/constraint_satisfaction.png",
        "recurrent distilled constraint satisfaction",
    ),
    ("memory", "eval_recurrent/memory_probe.png", "what the recurrent policy's memory holds"),
    ("recurrent", "eval_recurrent/trajectories.png", "one long trajectory, expert and recurrent"),
    ("GAIL", "eval_distilled/learning_curve.png", "GAIL learning curve"),
    ("JS", "eval_distilled/occupancy_expert_vs_distilled.png", "occupancy, expert vs distilled"),
    ("baseline", "eval_baseline/constraint_satisfaction.png", "primal-dual baseline"),
    ("comparison", "expert_vs_baseline.png", "expert vs primal-dual baseline"),
]


def _read(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def _policy_row(ev: dict[str, Any], cmp: dict[str, Any] | None = None) -> dict[str, Any]:
    """One policy's summary row; ``cmp`` (a comparison.json) adds the imitation criterion."""
    row = {
        "meets_criterion": ev["meets_criterion"] and (cmp is None or cmp["meets_js"]),
        "criterion": ev["criterion"],
        "runs": ev["runs"],
        "steps": ev["steps"],
        "regions": {
            n: {
                k: r[k]
                for k in ("mean", "worst", "lambda_final_mean", "lambda_final_max", "lambda_max")
            }
            for n, r in ev["regions"].items()
        },
        "occupancy_js": None if cmp is None else cmp["occupancy_js"],
        "imitation_js": None if cmp is None else cmp["imitation"]["imitation_js"],
        "imitation_js_limit": None if cmp is None else cmp["imitation"]["limit"],
    }
    if "memory_probe" in ev:
        row["memory_probe_r2"] = {n: r["r2"] for n, r in ev["memory_probe"]["regions"].items()}
    return row


def build_summary(
    out: Path,
    profile: str,
    stage_names: list[str],
    budgets: dict[str, str],
    plan: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Collect the stages' JSON outputs into one summary (plain data); ``budgets``: what each
    stage does (:func:`gail_trainer.pipeline.eta.stage_budgets`); ``plan``: the ETA made for these
    configs (``eta.json``), put beside each stage's wall time."""
    cmp = _read(out / "eval_distilled" / "comparison.json")
    rec = _read(out / "eval_recurrent" / "comparison.json")
    expert_meta = _read(out / "expert.json")["training"]
    distilled_meta = _read(out / "distilled.json")["training"]
    base_meta = _read(out / "baseline.json")["training"]
    stages = {}
    for name in stage_names:
        marker = _read(out / f".{name}.done.json")
        stages[name] = {"wall_s": marker["wall_s"]}
        if "waited_s" in marker:  # it ran alongside other stages: the job waited only this
            stages[name]["waited_s"] = marker["waited_s"]
        stages[name]["budget"] = budgets[name]
        if plan is not None:
            stages[name]["eta_s"] = plan["stages"][name]["eta_s"]
    stages["expert"]["env_steps"] = expert_meta["env_steps"]
    stages["baseline"]["env_steps"] = base_meta["total_steps"]
    stages["gail"]["env_steps"] = distilled_meta["env_steps"]
    rec_meta = _read(out / "recurrent.json")["training"]
    stages["recurrent"]["offline"] = (
        f"{rec_meta['epochs']} epochs over {rec_meta['demo_transitions']} demo transitions"
    )
    graphs = {k: _read(out / f"graph_{k}.json") for k in ("expert", "distilled", "recurrent")}
    for k in graphs:
        stages[f"graph_{k}"]["env_steps"] = graphs[k]["steps"]
    demos = _read(out / "demos.json")
    stages["demos"]["env_steps"] = demos["transitions"]
    return {
        "profile": profile,
        "policies": {
            "A-CRL expert": _policy_row(_read(out / "eval_expert" / "evaluation.json")),
            "primal-dual baseline": _policy_row(_read(out / "eval_baseline" / "evaluation.json")),
            "GAIL distilled pi(s)": _policy_row(cmp["distilled"], cmp),
            "recurrent distilled": _policy_row(rec["distilled"], rec),
            "tabular bound": _policy_row(_read(out / "eval_tabular" / "evaluation.json")),
        },
        "expert_split_half_js": cmp["expert_split_half_js"],
        "demo_split_half_js": cmp["imitation"]["demo_split_half_js"],
        "distilled_meets_js": cmp["meets_js"],
        "distilled_meets_criterion": cmp["meets_criterion"],
        "recurrent_meets_criterion": rec["meets_criterion"],
        "graphs": {
            k: {
                "steps": g["steps"],
                "steps_per_s": g["steps_per_s"],
                "time_fraction": dict(zip(g["regions"], g["time_fraction"], strict=True)),
                "lambda_final": dict(zip(g["regions"], g["lambda_final"], strict=True)),
                "bag": g["bag"],
                "bag_vs_evaluate": g["bag_vs_evaluate"],
            }
            for k, g in graphs.items()
        },
        "demos": demos,
        "gail_bc": distilled_meta.get("bc"),
        "gail_exported_at_env_steps": (distilled_meta.get("selected") or {}).get(
            "env_steps", distilled_meta["env_steps"]
        ),
        "stages": stages,
        # the job's own time: a stage run alongside counts the time the job waited for it
        "total_wall_s": round(sum(s.get("waited_s", s["wall_s"]) for s in stages.values()), 1),
        "total_eta_s": None if plan is None else plan["total_eta_s"],
    }


def _table(summary: dict[str, Any]) -> list[str]:
    regions = list(next(iter(summary["policies"].values()))["regions"])
    head = "| policy | criterion | " + " | ".join(
        f"{n} mean | {n} worst | {n} final lambda (mean / max)" for n in regions
    )
    lines = [
        head + " | imitation JS (limit) | JS to expert |",
        "|" + "---|" * (2 + 3 * len(regions) + 2),
    ]
    for label, p in summary["policies"].items():
        met = "met" if p["meets_criterion"] else "**not met**"
        cells = [label, f"{met} ({criterion_text(p['criterion'])})"]
        for n in regions:
            r = p["regions"][n]
            cells += [
                f"{r['mean']:.4f}",
                f"{r['worst']:.4f}",
                f"{r['lambda_final_mean']:.2f} / {r['lambda_final_max']:.2f}",
            ]
        im = p["imitation_js"]
        cells.append("" if im is None else f"{im:.4f} ({p['imitation_js_limit']:.4f})")
        js = p["occupancy_js"]
        cells.append(
            "reference" if label == "A-CRL expert" else ("" if js is None else f"{js:.4f}")
        )
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _bc_sentence(bc: dict[str, Any] | None) -> str:
    """The warm start's fit beside the tabular imitator's, when both were measured."""
    if not bc or "table_heldout_nll" not in bc:
        return ""
    return (
        f" Its behavioural-cloning fit: held-out NLL {bc['bc_heldout_nll']:.4f} nats against the "
        f"tabular imitator's {bc['table_heldout_nll']:.4f} on the same "
        f"{bc['heldout_transitions']} held-out demo transitions."
    )


def _wall(stage: dict[str, Any], unit: str = "") -> str:
    """A stage's wall time; for one run alongside others, also the time the job waited."""
    wall = f"{stage['wall_s']:.1f}{unit}"
    if "waited_s" not in stage:
        return wall
    return f"{wall} (alongside; the job waited {stage['waited_s']:.1f}{unit})"


def _eta(seconds: float | None) -> str:
    return "" if seconds is None else f"{seconds:.0f}"


def write_markdown(out: Path, summary: dict[str, Any]) -> Path:
    """``report.md`` in ``out``: summary table, stages, live graphs, every figure."""
    s = summary
    bound = s["policies"]["tabular bound"]["regions"]
    lines = [
        f"# acrl report ({s['profile']} profile)",
        "",
        "A-CRL expert pi(s, lambda) trained with SAC (thesis Alg. 1), executed with the dual "
        "dynamics (Alg. 2), distilled with GAIL into pi(s) (Alg. 3) and, beyond the thesis, by "
        "sequence behavioural cloning into a recurrent pi over the pose history. Evaluation: "
        f"{s['policies']['A-CRL expert']['runs']} runs x "
        f"{s['policies']['A-CRL expert']['steps']} steps from uniform starts, lambda_0 = 0.",
        "",
        "## Summary",
        "",
        *_table(s),
        "",
        "Criteria come from each region's requirement c_i. **Per run** (the expert's, and the "
        "recurrent policy's, which is meant to reproduce it): mean >= c_i and worst run >= "
        "c_i - 0.01. **In expectation** (the thesis's claim for the memoryless pi(s), "
        "pass/fail): mean >= c_i; its worst run is reported against the memoryless bound, the "
        "tabular occupancy imitator of the same demos. Both distilled policies must also "
        "imitate: JS to the demos under their own protocol <= 2 x the demos' split-half of the "
        f"same size ({s['demo_split_half_js']:.4f} bits). JS to the expert under the evaluation "
        f"protocol is reported beside it (expert split-half {s['expert_split_half_js']:.4f}).",
        "",
        f"pi(s): imitation JS {'met' if s['distilled_meets_js'] else '**not met**'}, criterion "
        f"{'met' if s['distilled_meets_criterion'] else '**not met**'}; worst run "
        + ", ".join(
            f"{n} {r['worst']:.3f} (bound {bound[n]['worst']:.3f})"
            for n, r in s["policies"]["GAIL distilled pi(s)"]["regions"].items()
        )
        + f". Its file is GAIL's evaluated checkpoint at {s['gail_exported_at_env_steps']} learner "
        "env steps (0: the behavioural-cloning warm start)."
        + _bc_sentence(s.get("gail_bc"))
        + " Recurrent pi(s_t | s_0..s_t): "
        f"criterion {'met' if s['recurrent_meets_criterion'] else '**not met**'}; R^2 of a "
        "linear readout of its memory onto lambda: "
        + ", ".join(
            f"{n} {v:.3f}"
            for n, v in s["policies"]["recurrent distilled"].get("memory_probe_r2", {}).items()
        )
        + ".",
        "",
        "## Stages",
        "",
        f"Profile `{s['profile']}`; each stage's budget as configured, its env steps as run"
        + (
            "; the ETA measured by probes before the job (`eta.json`)."
            if s["total_eta_s"] is not None
            else "."
        ),
        "",
        "| stage | budget | wall time (s) | ETA (s) | env steps |",
        "|---|---|---|---|---|",
        *(
            f"| {name} | {st['budget']} | {_wall(st)} | {_eta(st.get('eta_s'))} | "
            f"{st.get('env_steps', st.get('offline', ''))} |"
            for name, st in s["stages"].items()
        ),
        f"| total | | {s['total_wall_s']:.1f} | {_eta(s['total_eta_s'])} | |",
        "",
        "## Live ROS 2 graph (sim_node, dual_updater_node, policy_node over DDS), recorded",
        "",
        "| policy file | steps | steps/s | time fraction | final lambda | bag vs evaluate |",
        "|---|---|---|---|---|---|",
    ]
    for k, g in s["graphs"].items():
        tf = ", ".join(f"{n} {v:.3f}" for n, v in g["time_fraction"].items())
        lam = ", ".join(f"{n} {v:.2f}" for n, v in g["lambda_final"].items())
        bve = ", ".join(f"{n}: z {v['z']:+.2f}" for n, v in g["bag_vs_evaluate"]["regions"].items())
        ok = "within" if g["bag_vs_evaluate"]["within_sampling_error"] else "**outside**"
        lines.append(
            f"| {k} | {g['steps']} | {g['steps_per_s']:.0f} | {tf} | {lam} | {bve} ({ok}) |"
        )
    d = s["demos"]
    lines += [
        "",
        f"Demonstrations: {d['runs']} runs x {d['steps']} steps ({d['transitions']} transitions), "
        "time in regions "
        + ", ".join(f"{n} {v:.3f}" for n, v in d["time_in_regions"].items())
        + f"; bag `{d['bag']}`.",
        "",
        "## Figures",
        "",
    ]
    for fig, rel, caption in FIGURES:
        if (out / rel).exists():
            lines += [f"### {fig}: {caption}", "", f"![{caption}]({rel})", ""]
    path = out / "report.md"
    tmp = path.with_name(".report.md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    write_json(out / "summary.json", summary)
    return path


def print_summary(summary: dict[str, Any], out: Path) -> None:
    """The one-screen summary at the end of the main job."""
    s = summary
    print()
    print(f"acrl main job ({s['profile']}): report {out / 'report.md'}")
    for label, p in s["policies"].items():
        js = (
            ""
            if p["imitation_js"] is None
            else (
                f", imitation JS {p['imitation_js']:.4f} (limit {p['imitation_js_limit']:.4f}), "
                f"JS to expert {p['occupancy_js']:.4f}"
            )
        )
        met = "met" if p["meets_criterion"] else "NOT met"
        print(f"  {label}: criterion {met} ({criterion_text(p['criterion'])}){js}")
        for n, r in p["regions"].items():
            print(
                f"    {n:>6}: mean {r['mean']:.4f} worst {r['worst']:.4f} "
                f"final lambda {r['lambda_final_mean']:.2f}"
            )
    for k, g in s["graphs"].items():
        tf = ", ".join(f"{n} {v:.3f}" for n, v in g["time_fraction"].items())
        ok = "within" if g["bag_vs_evaluate"]["within_sampling_error"] else "OUTSIDE"
        print(
            f"  live graph ({k}): {g['steps']} steps at {g['steps_per_s']:.0f} steps/s, {tf}; "
            f"bag vs evaluate {ok} sampling error; bag {g['bag']}"
        )
    print(
        "  wall time: "
        + ", ".join(f"{k} {_wall(v, ' s')}" for k, v in s["stages"].items())
        + f" (total {s['total_wall_s']:.1f} s"
        + ("" if s["total_eta_s"] is None else f"; ETA was {s['total_eta_s']:.0f} s")
        + ")"
    )
