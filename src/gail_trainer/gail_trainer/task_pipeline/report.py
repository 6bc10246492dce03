"""The task pipeline's report: ``summary.json``, ``report.md`` and its figures. No ROS.

Figures: the top view of runs (trajectories with heading, regions, hazards, the patrol route)
for tasks that have one; the running average of every requirement and of the objective over a
run, with lambda, for every task; a dot per run (its objective against each requirement) for
every policy.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from acrl_sim.tasks.api import Task  # noqa: E402
from gail_trainer.task_pipeline.evaluate import TaskRollout  # noqa: E402

COLORS = {
    "expert": "tab:green",
    "primal_dual": "tab:orange",
    "unconstrained": "tab:gray",
    "recurrent": "tab:blue",
    "memoryless": "tab:purple",
}
LABELS = {
    "expert": "A-CRL expert",
    "primal_dual": "primal-dual (SAC-Lagrangian)",
    "unconstrained": "unconstrained SAC",
    "recurrent": "recurrent (lambda-free)",
    "memoryless": "memoryless pi(s)",
}


def top_view(task: Task, rollouts: dict[str, TaskRollout], path: Path, steps: int = 400) -> bool:
    """Trajectories of the first run of each policy over its first ``steps`` steps."""
    view = task.top_view()
    if view is None:
        return False
    fig, axes = plt.subplots(1, len(rollouts), figsize=(4.2 * len(rollouts), 4.4), squeeze=False)
    for ax, (name, ro) in zip(axes[0], rollouts.items(), strict=True):
        for d in view.discs:
            hazard = d.kind == "hazard"
            ax.add_patch(
                Circle(
                    d.center, d.radius, color="tab:red" if hazard else "tab:green", alpha=0.25, lw=0
                )
            )
            ax.annotate(d.name, d.center, ha="center", va="center", fontsize=7)
        if view.path:
            px, py = np.array(view.path).T
            ax.plot(px, py, ls=":", c="k", lw=0.8)
        s = ro.states[:steps, 0].astype(np.float64)
        ax.plot(s[:, view.x], s[:, view.y], c=COLORS.get(name, "k"), lw=0.8)
        if view.heading is not None:
            k = slice(None, None, 12)
            th = s[k, view.heading]
            ax.quiver(
                s[k, view.x],
                s[k, view.y],
                np.cos(th),
                np.sin(th),
                angles="xy",
                scale=25,
                width=0.004,
                color=COLORS.get(name, "k"),
            )
        ax.plot(*s[0, [view.x, view.y]], "ko", ms=4)
        x0, x1, y0, y1 = view.extent
        ax.set(
            xlim=(x0, x1),
            ylim=(y0, y1),
            aspect="equal",
            title=f"{LABELS.get(name, name)}\nfirst {len(s)} steps of run 0",
        )
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def time_series(task: Task, name: str, ro: TaskRollout, path: Path) -> None:
    """Running averages of the requirements and the objective over every run (mean and the
    band to the worst run), and lambda of the first run."""
    t = np.arange(1, ro.rewards.shape[0] + 1)[:, None]
    m = task.num_constraints
    fig, axes = plt.subplots(1, m + 2, figsize=(3.6 * (m + 2), 3.2))
    for i, cname in enumerate(task.constraint_names):
        run = np.cumsum(ro.rewards[:, :, i], axis=0) / t
        ax = axes[i]
        ax.fill_between(t[:, 0], run.min(axis=1), run.max(axis=1), alpha=0.25)
        ax.plot(t[:, 0], run.mean(axis=1), lw=1)
        ax.axhline(task.requirements[i], c="k", ls="--", lw=0.8)
        lo = min(task.requirements[i] - 0.1, float(run[len(run) // 10 :].min()))
        ax.set(title=f"{cname}: running fraction", xlabel="step", ylim=(max(lo, -0.05), 1.02))
    obj = np.cumsum(ro.objective, axis=0) / t
    axes[m].fill_between(t[:, 0], obj.min(axis=1), obj.max(axis=1), alpha=0.25)
    axes[m].plot(t[:, 0], obj.mean(axis=1), lw=1)
    axes[m].set(title=f"{task.objective_name}: running average", xlabel="step")
    for i, cname in enumerate(task.constraint_names):
        axes[m + 1].plot(ro.lambdas[:, 0, i], lw=0.8, label=cname)
    axes[m + 1].set(title="lambda (Algorithm 2), run 0", xlabel="step")
    axes[m + 1].legend(fontsize=7)
    fig.suptitle(LABELS.get(name, name), fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def per_run(task: Task, summaries: dict[str, dict[str, Any]], path: Path) -> None:
    """A dot per run: its objective against each requirement, one colour per policy."""
    m = task.num_constraints
    fig, axes = plt.subplots(1, m, figsize=(4.4 * m, 3.8), squeeze=False)
    for i, cname in enumerate(task.constraint_names):
        ax = axes[0, i]
        for name, s in summaries.items():
            ax.scatter(
                s["regions"][cname]["per_run"],
                s["objective"]["per_run"],
                s=8,
                alpha=0.6,
                c=COLORS.get(name, "k"),
                label=LABELS.get(name, name),
            )
        c = task.requirements[i]
        ax.axvline(c, c="k", ls="--", lw=0.8)
        ax.axvline(c - 0.01, c="k", ls=":", lw=0.8)
        ax.set(xlabel=f"{cname} (per run)", ylabel=f"{task.objective_name} (per run)")
    axes[0, 0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def benchmark_per_run(task: Task, summaries: dict[str, dict[str, Any]], path: Path) -> None:
    """A dot per run in the benchmark's units: its cost (steps over the threshold; a symlog
    axis, so that unconstrained SAC's hundreds show beside the budget) and its return."""
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    limit = None
    for name, s in summaries.items():
        ret, cost, limit = task.benchmark_runs(s)
        ax.scatter(cost, ret, s=9, alpha=0.6, c=COLORS.get(name, "k"), label=LABELS.get(name, name))
    if limit is not None:
        ax.axvline(limit, c="k", ls="--", lw=0.8, label=f"budget {limit:g}")
    ax.set_xscale("symlog", linthresh=10.0)
    ax.set_xlim(left=-0.5)
    ax.set(xlabel="cost of the run (steps over the velocity threshold)", ylabel="return of the run")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _cell(r: dict[str, Any]) -> str:
    return f"{r['mean']:.4f} / {r['worst']:.4f}"


def table(task: Task, summary: dict[str, Any]) -> str:
    """The summary table (markdown): one row per policy, mean / worst per requirement and of
    the objective, the criterion and whether it is met."""
    cols = [f"{n} (c {c:g})" for n, c in zip(task.constraint_names, task.requirements, strict=True)]
    head = [
        "policy",
        f"{task.objective_name} mean / worst",
        *[f"{c} mean / worst" for c in cols],
        "criterion",
        "met",
        "imitation JS / limit",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, s in summary["policies"].items():
        crit = s["criterion"]["name"] if s["criterion"] else "none (yardstick)"
        met = "-" if s["criterion"] is None else ("yes" if s["meets_criterion"] else "no")
        imit = s.get("imitation")
        im = "-" if not imit else f"{imit['js']:.4f} / {imit['limit']:.4f}"
        row = [
            LABELS.get(name, name),
            _cell(s["objective"]),
            *[_cell(s["regions"][n]) for n in task.constraint_names],
            crit,
            met,
            im,
        ]
        lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines)


def benchmark_table(task: Task, summary: dict[str, Any]) -> str:
    """Our learners in the benchmark's units beside its published figures (markdown)."""
    head = "| source | algorithm | steps | return | cost | runs over the budget |"
    lines = [head, "|---|---|---|---|---|---|"]
    steps = summary.get("training", {})
    for name, b in summary["benchmark"].items():
        n = steps.get(name, {}).get("env_steps", "-")
        lines.append(
            f"| measured here | {LABELS.get(name, name)} | {n} | {b['return_mean']:.1f} "
            f"(worst run {b['return_worst']:.1f}) | {b['cost_mean']:.2f} (worst run "
            f"{b['cost_worst']:.0f}) | {b['runs_over_budget']} of {b['runs']} |"
        )
    for p in task.published:
        ret, cost = p["return"], p.get("cost")
        c = "-" if cost is None else f"{cost[0]:.2f} +- {cost[1]:.2f} (over seeds)"
        lines.append(
            f"| published (OmniSafe, {p['steps'] / 1e6:g}M steps) | {p['algorithm']} | "
            f"{p['steps']} | {ret[0]:.2f} +- {ret[1]:.2f} (over seeds) | {c} | - |"
        )
    return "\n".join(lines)


def write(out: Path, task: Task, summary: dict[str, Any], figures: list[str]) -> Path:
    """``summary.json`` and ``report.md`` in ``out``."""
    slim = json.loads(json.dumps(summary))
    for s in slim["policies"].values():
        s["objective"].pop("per_run", None)
        for r in s["regions"].values():
            r.pop("per_run", None)
    (out / "summary.json").write_text(json.dumps(slim, indent=1) + "\n")
    lines = [
        f"# acrl task report: {task.name}",
        "",
        f"Task config: `{task.source}`; {summary['runs']} runs of {summary['steps']} steps "
        "under Algorithm 2 per policy (lambda_0 = 0), seeded.",
        "",
        table(task, summary),
        "",
        "Mean / worst are over runs of each run's average. Per run: mean >= c and worst "
        ">= c - 0.01; in expectation: mean >= c.",
        "",
    ]
    for key, text in summary.get("notes", {}).items():
        lines.append(f"- **{key}**: {text}")
    if summary.get("benchmark"):
        lines += [
            "",
            f"The benchmark's units: return and cost per {summary['steps']}-step run (cost: "
            "the steps over the velocity threshold; budget "
            f"{next(iter(summary['benchmark'].values()))['cost_limit']:g}). Ours: mean and "
            "worst of our runs; published: mean +- SD over seeds of episode means.",
            "",
            benchmark_table(task, summary),
        ]
    if summary.get("graph"):
        lines += [
            "",
            "Live graph (three DDS processes, lock-step, recorded; check against the "
            "offline core; z-score of the run's averages against the evaluation's runs):",
            "",
            "| policy | steps | steps/s | exact | max state error | z |",
            "|---|---|---|---|---|---|",
        ]
        for name, g in summary["graph"].items():
            z = ", ".join(f"{k} {v:+.2f}" for k, v in g["z_vs_evaluation"].items())
            lines.append(
                f"| {LABELS.get(name, name)} | {g['steps']} | {g['steps_per_s']} | "
                f"{g['check']['exact']} | {g['check']['state_error']:.1e} | {z} |"
            )
    lines.append("")
    lines += [f"![{f}]({f})" for f in figures]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
