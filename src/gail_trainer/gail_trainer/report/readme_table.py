"""The README's results table, written from the jobs' own summaries (never by hand).

* :func:`results_table`: the thesis task's main job (``summary.json`` of ``main_job``): per
  policy its criterion, mean / worst run per region, imitation JS against its limit, met;
* :func:`task_line`: one line for a task pipeline's job (``summary.json`` of
  ``task_pipeline.job``): the expert's, the recurrent and the memoryless policy's figures,
  and the benchmark's units when the task is one.

``python -m gail_trainer.report.readme_table --readme README.md MAIN_SUMMARY [TASK_SUMMARY ...]``
rewrites the block between the README's ``<!-- results:begin -->`` and ``<!-- results:end -->``
markers; ``--check`` only says whether it is current (exit 1 if not).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
#: the three learners of a task pipeline, as the benchmark line names them
LEARNER_NAMES = {"expert": "A-CRL", "primal_dual": "SAC-Lagrangian", "unconstrained": "SAC"}


def _fig(v: float | None) -> str:
    return "—" if v is None else f"{v:.4f}"


def results_table(summary: dict[str, Any]) -> str:
    """Markdown: one row per policy of the main job's summary."""
    policies = summary["policies"]
    regions = list(next(iter(policies.values()))["regions"])
    head = ["policy", "criterion", *[f"{r} mean / worst" for r in regions], "imitation JS / limit"]
    head.append("met")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, p in policies.items():
        crit = p["criterion"]["name"]
        cells = [name, crit]
        cells += [
            f"{_fig(p['regions'][r]['mean'])} / {_fig(p['regions'][r]['worst'])}" for r in regions
        ]
        js = p.get("imitation_js")
        cells.append("—" if js is None else f"{js:.4f} / {p['imitation_js_limit']:.4f}")
        cells.append("yes" if p["meets_criterion"] else "**no**")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def task_line(summary: dict[str, Any]) -> str:
    """One bullet for a task pipeline's summary."""
    task = summary["task"]["task"]
    pol = summary["policies"]

    def figs(name: str) -> str:
        p = pol[name]
        reqs = ", ".join(f"{r} {v['mean']:.4f} / {v['worst']:.4f}" for r, v in p["regions"].items())
        o = p["objective"]
        met = "criterion met" if p.get("meets_criterion") else "criterion **not met**"
        if name == "memoryless":
            met = met.replace("criterion", "criterion in expectation")
        imit = p.get("imitation")
        if imit:
            yes = "met" if imit["met"] else "**not met**"
            met += f"; imitation JS {imit['js']:.4f} / limit {imit['limit']:.4f}, {yes}"
        return f"{o['name']} {o['mean']:.4f} / {o['worst']:.4f}, {reqs} ({met})"

    text = f"- **{task}** ({summary['runs']} runs × {summary['steps']} steps, mean / worst): "
    text += f"expert {figs('expert')}; recurrent λ-free {figs('recurrent')}"
    if "memoryless" in pol:
        text += f"; memoryless π(s) {figs('memoryless')}"
    bench = summary.get("benchmark")
    if bench:
        text += "; per run, return and cost: " + ", ".join(
            f"{LEARNER_NAMES[n]} {b['return_mean']:.0f} (worst {b['return_worst']:.0f}), cost "
            f"{b['cost_mean']:.1f} (worst {b['cost_worst']:.0f}, {b['runs_over_budget']} runs "
            "over the budget)"
            for n, b in bench.items()
            if n in LEARNER_NAMES
        )
    return text + "."


def block(main: dict[str, Any], tasks: list[dict[str, Any]]) -> str:
    """The README's block: the table, then a line per task."""
    parts = [results_table(main), ""]
    parts += [task_line(t) for t in tasks]
    return "\n".join([BEGIN, *parts, END])


def replace_block(text: str, new: str) -> str:
    """``text`` with its results block replaced; ValueError if it has no (single) block."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"expected one {BEGIN} ... {END} block")
    head, rest = text.split(BEGIN)
    return head + new + rest.split(END, 1)[1]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Write the README's results table.")
    ap.add_argument("--readme", required=True)
    ap.add_argument("--check", action="store_true", help="only check that it is current")
    ap.add_argument("main", help="the main job's summary.json")
    ap.add_argument("tasks", nargs="*", help="task pipelines' summary.json")
    args = ap.parse_args(argv)
    try:
        main_summary = json.loads(Path(args.main).read_text())
        tasks = [json.loads(Path(t).read_text()) for t in args.tasks]
        readme = Path(args.readme).read_text()
        new = replace_block(readme, block(main_summary, tasks))
    except (OSError, ValueError, KeyError) as exc:
        print(f"readme_table: error: {exc}", file=sys.stderr)
        sys.exit(2)
    if args.check:
        sys.exit(0 if new == readme else 1)
    Path(args.readme).write_text(new)


if __name__ == "__main__":
    main()
