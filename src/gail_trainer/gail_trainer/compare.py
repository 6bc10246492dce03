"""The distilled policy against its expert: criterion, occupancy JS, thesis figs. 8-11. No ROS.

Occupancy distance: JS divergence (bits) between the 50 x 50 state-visitation histograms of
the distilled policy and the expert, both under the evaluation protocol (R runs x T steps from
uniform starts, Algorithm 2), against the expert's **split-half** JS: the same statistic between
two independent expert samples of the same size (seeds 0 and 1). The criterion is
``JS(distilled, expert) <= 2 x split-half``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy
from acrl_sim.world import TaskConfig
from gail_trainer import figures
from gail_trainer.evaluate import write_json, write_report
from gail_trainer.evaluation import evaluate, occupancy_histogram, occupancy_js, rollout

JS_FACTOR = 2.0


def compare(
    expert: Policy,
    distilled: Policy,
    task: TaskConfig,
    out_dir: Path,
    demo_states: np.ndarray | None = None,
    history: list[dict] | None = None,
    split_half_demos: float | None = None,
    runs: int = 100,
    steps: int = 5000,
    trajectory_steps: int = 25_000,
) -> dict[str, Any]:
    """Evaluate ``distilled`` (report in ``out_dir``), its JS to ``expert``, and the figures."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary, ro = evaluate(distilled, task, runs, steps, seed=0)
    write_report(distilled, task, summary, ro, out_dir, "GAIL distilled")
    ex_a = rollout(expert, task, runs, steps, seed=0)
    ex_b = rollout(expert, task, runs, steps, seed=1)
    split_half = occupancy_js(ex_a.states, ex_b.states, task.size)
    js = occupancy_js(ro.states, ex_a.states, task.size)
    files = {}
    if demo_states is not None:
        figures.occupancy(
            occupancy_histogram(demo_states, task.size),
            task,
            out_dir / "demo_occupancy.png",
            f"expert demonstrations: occupancy ({len(demo_states)} steps, thesis fig. 8)",
        )
        files["demo_occupancy"] = "demo_occupancy.png"
    figures.occupancy(
        [occupancy_histogram(ex_a.states, task.size), occupancy_histogram(ro.states, task.size)],
        task,
        out_dir / "occupancy_expert_vs_distilled.png",
        f"occupancy, {runs} runs x {steps} steps: JS {js:.4f} bits "
        f"(expert split-half {split_half:.4f})",
        ["A-CRL expert pi(s, lambda)", "distilled pi(s)"],
    )
    files["occupancy_expert_vs_distilled"] = "occupancy_expert_vs_distilled.png"
    start = np.array([[5.0, 5.0]])
    traj = {
        "A-CRL expert": rollout(expert, task, 1, trajectory_steps, seed=7, starts=start),
        "GAIL distilled": rollout(distilled, task, 1, trajectory_steps, seed=7, starts=start),
    }
    figures.trajectories(
        {k: v.states[:, 0, :] for k, v in traj.items()},
        task,
        out_dir / "trajectories.png",
        f"one {trajectory_steps}-step trajectory from (5, 5) (thesis fig. 10)",
    )
    files["trajectories"] = "trajectories.png"
    if history:
        figures.learning_curve(history, task, out_dir / "learning_curve.png", split_half_demos)
        files["learning_curve"] = "learning_curve.png"
    result = {
        "distilled": summary,
        "occupancy_js": js,
        "expert_split_half_js": split_half,
        "js_factor": JS_FACTOR,
        "meets_js": bool(js <= JS_FACTOR * split_half),
        "meets_criterion": bool(summary["meets_criterion"] and js <= JS_FACTOR * split_half),
        "trajectory_time_fraction": {
            k: dict(zip(task.region_names, v.time_fractions[0].tolist(), strict=True))
            for k, v in traj.items()
        },
        "files": files,
    }
    write_json(out_dir / "comparison.json", result)
    return result
