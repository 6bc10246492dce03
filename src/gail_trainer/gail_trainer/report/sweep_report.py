"""The report of a sweep: tables and figures from its trials' own evaluation files.

Written in the experiment folder (``OUT/<name>``):

* ``results.csv``: one row per trial, method and region: the grid values, seed, requirement,
  mean and worst-run time fraction, final lambda (mean over runs), whether the method met its
  criterion (the expert's per-run one for the expert and the baseline);
* ``results.md``: per grid point and method, over the seeds: the mean fraction, the worst run
  of all seeds, the final lambda, and in how many seeds the criterion was met; then the largest
  value of the first axis met per run, per method and seed;
* ``frontier_fraction.png`` (mean and worst-run fraction against the first axis, the
  requirement drawn when the axis is one), ``frontier_lambda.png`` (the final lambda),
  ``frontier_largest_met.png`` (the largest value met per run, per method and seed).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from gail_trainer.report.figures import _save  # noqa: E402

#: one colour per method (not the regions' red and blue)
METHOD_COLORS = ["tab:green", "tab:purple", "tab:orange", "tab:brown"]


def _color(i: int) -> str:
    return METHOD_COLORS[i % len(METHOD_COLORS)]


COLUMNS = [
    "trial",
    "seed",
    "method",
    "region",
    "requirement",
    "mean",
    "worst",
    "lambda_final_mean",
    "meets_criterion",
]


def _x_axis(grid) -> tuple[str | None, list[Any]]:
    if not grid.axes:
        return None, []
    name = next(iter(grid.axes))
    return name, grid.axes[name]


def _groups(rows, axes):
    """(grid values, method) -> seed -> rows of that trial."""
    out: dict[tuple[Any, str], dict[int, list[dict]]] = {}
    for r in rows:
        key = (json.dumps([r[a] for a in axes]), r["method"])
        out.setdefault(key, {}).setdefault(r["seed"], []).append(r)
    return out


def largest_met(rows, axis) -> dict[str, dict[int, Any]]:
    """Per method and seed: the largest first-axis value whose trial met its criterion (None:
    none met). With other axes in the grid, a value counts when every trial at it met."""
    met: dict[str, dict[int, dict[Any, bool]]] = {}
    for r in rows:
        per = met.setdefault(r["method"], {}).setdefault(r["seed"], {})
        x = r.get(axis) if axis else 0
        per[x] = per.get(x, True) and bool(r["meets_criterion"])
    return {
        method: {
            seed: max((x for x, ok in xs.items() if ok), default=None) for seed, xs in seeds.items()
        }
        for method, seeds in met.items()
    }


def write_sweep_report(exp_dir: Path, grid, rows: list[dict[str, Any]]) -> list[str]:
    """Write the tables and figures of ``rows`` (``sweep.sweep_rows``) for ``grid`` (a
    ``sweep.Grid``); returns the summary lines printed by ``sweep``."""
    axes = list(grid.axes)
    cols = COLUMNS[:1] + axes + COLUMNS[1:]
    with open(exp_dir / "results.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    axis, xs = _x_axis(grid)
    groups = _groups(rows, axes)
    seeds = len(grid.seeds)
    lines = [
        f"# Sweep `{grid.name}`",
        "",
        f"Profile `{grid.profile}`, stages {', '.join(grid.stages)}, seeds {grid.seeds}; fixed "
        f"settings {grid.fixed or 'none'}. Every figure is an evaluation of the trial's own "
        "policy file (runs x steps of the profile). *mean*: the mean over seeds of the mean "
        "time fraction; *worst*: the worst run over all seeds; *lambda_T*: the final lambda, "
        "mean over runs and seeds; *met*: seeds in which the method met its criterion.",
        "",
    ]
    if axis is not None:
        lines.append(f"Grid axis on the figures: `{axis}`.")
        lines.append("")
    regions = list(dict.fromkeys(r["region"] for r in rows))
    head = [*(axes or ["point"]), "method"]
    for reg in regions:
        head += [f"{reg} mean", f"{reg} worst", f"{reg} lambda_T"]
    head.append(f"met (of {seeds})")
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (_, method), per_seed in groups.items():
        trial_rows = [r for rs in per_seed.values() for r in rs]
        first = trial_rows[0]
        cells = [str(first.get(a)) for a in axes] if axes else ["-"]
        cells.append(method)
        for reg in regions:
            rr = [r for r in trial_rows if r["region"] == reg]
            lams = [r["lambda_final_mean"] for r in rr]
            cells += [
                f"{np.mean([r['mean'] for r in rr]):.3f}",
                f"{min(r['worst'] for r in rr):.3f}",
                "-" if None in lams else f"{np.mean(lams):.2f}",  # the objective has no lambda
            ]
        met = sum(all(r["meets_criterion"] for r in rs) for rs in per_seed.values())
        cells.append(f"{met}/{len(per_seed)}")
        lines.append("| " + " | ".join(cells) + " |")
    best = largest_met(rows, axis)
    summary = [f"[sweep] {len(rows)} rows from {len({r['trial'] for r in rows})} trials"]
    if axis is not None:
        lines += ["", f"Largest `{axis}` met per run (its criterion), per seed:", ""]
        for method, per_seed in best.items():
            vals = ", ".join(f"seed {s}: {v}" for s, v in sorted(per_seed.items()))
            lines.append(f"- {method}: {vals}")
            summary.append(f"[sweep] largest {axis} met by {method}: {vals}")
        _figures(exp_dir, rows, axis, xs, best)
    (exp_dir / "results.md").write_text("\n".join(lines) + "\n")
    summary.append(f"[sweep] tables and figures in {exp_dir}")
    return summary


def _figures(exp_dir: Path, rows, axis: str, xs: list[Any], best) -> None:
    rows = [r for r in rows if r["lambda_final_mean"] is not None]  # not the objective
    numeric = all(isinstance(x, int | float) and not isinstance(x, bool) for x in xs)
    pos = {x: (float(x) if numeric else i) for i, x in enumerate(xs)}
    methods = list(dict.fromkeys(r["method"] for r in rows))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for j, figure in enumerate(("mean", "worst")):
        ax = axes[j]
        for i, method in enumerate(methods):
            mr = [r for r in rows if r["method"] == method]
            pts = {}
            for r in mr:
                pts.setdefault(r[axis], []).append(r[figure])
            x = [pos[k] for k in pts]
            agg = [np.mean(v) if figure == "mean" else np.min(v) for v in pts.values()]
            ax.plot(x, agg, "o-", color=_color(i), label=method)
            ax.scatter(
                [pos[r[axis]] for r in mr], [r[figure] for r in mr], s=8, color=_color(i), alpha=0.4
            )
        if axis.endswith("requirement") and numeric:
            lo, hi = min(pos.values()), max(pos.values())
            ax.plot([lo, hi], [lo, hi], "k:", label="requirement c")
        ax.set_xlabel(axis)
        ax.set_title(
            "mean time fraction (line: over seeds and regions)"
            if figure == "mean"
            else "worst run (line: worst of all seeds and regions)"
        )
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("time fraction in region")
    axes[0].legend()
    _save(fig, exp_dir / "frontier_fraction.png")

    fig, ax = plt.subplots(figsize=(6, 4.2))
    for i, method in enumerate(methods):
        pts = {}
        for r in (r for r in rows if r["method"] == method):
            pts.setdefault(r[axis], []).append(r["lambda_final_mean"])
        ax.plot(
            [pos[k] for k in pts],
            [np.mean(v) for v in pts.values()],
            "o-",
            color=_color(i),
            label=method,
        )
    ax.set_yscale("symlog", linthresh=1.0)
    ax.set_xlabel(axis)
    ax.set_ylabel("final lambda (mean over runs, seeds, regions)")
    ax.set_title("the dual variable at the end of the runs")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, exp_dir / "frontier_lambda.png")

    fig, ax = plt.subplots(figsize=(6, 4.2))
    seeds = sorted({s for per in best.values() for s in per})
    width = 0.8 / max(1, len(seeds))
    floor = min(pos.values()) - (1 if not numeric else 0.05)
    for k, seed in enumerate(seeds):
        vals = [best[m].get(seed) for m in methods]
        heights = [pos[v] - floor if v is not None else 0.0 for v in vals]
        ax.bar(
            np.arange(len(methods)) + k * width, heights, width, bottom=floor, label=f"seed {seed}"
        )
    ax.set_xticks(np.arange(len(methods)) + width * (len(seeds) - 1) / 2, methods)
    ax.set_ylabel(f"largest {axis} met per run")
    ax.set_title("largest requirement met (no bar: none)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend()
    _save(fig, exp_dir / "frontier_largest_met.png")
