"""A lambda-free policy (memoryless or recurrent) against its expert: criterion, occupancy JS,
thesis figs. 8-11. No ROS.

Two occupancy distances, both JS divergences (bits) between 50 x 50 state-visitation
histograms:

* the **imitation JS**, the criterion: the learner against the demos under the demos' own
  protocol, with the demos' split-half of the same sample size as yardstick
  (:func:`gail_trainer.distill.demos.imitation_js`; JS <= 2 x split-half);
* the **JS to the expert** under the evaluation protocol (R runs x T steps from uniform starts,
  Algorithm 2), against the expert's split-half of the same size (seeds 0 and 1), reported
  beside it: the demos' runs are shorter than the evaluation's, so an exact imitator of the
  demos need not match the expert's evaluation occupancy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from acrl_policy.policy_file import Policy
from acrl_sim.world import TaskConfig
from gail_trainer.distill.demos import JS_FACTOR, Demos, imitation_js
from gail_trainer.report import figures
from gail_trainer.report.evaluate import write_json, write_report
from gail_trainer.report.evaluation import evaluate, occupancy_histogram, occupancy_js, rollout


def compare(
    expert: Policy,
    distilled: Policy,
    task: TaskConfig,
    out_dir: Path,
    demos: Demos,
    history: list[dict] | None = None,
    runs: int = 100,
    steps: int = 5000,
    trajectory_steps: int = 25_000,
    label: str = "GAIL distilled",
) -> dict[str, Any]:
    """Evaluate ``distilled`` (report in ``out_dir``), its imitation JS to ``demos``, its JS to
    ``expert``, and the figures."""
    out_dir.mkdir(parents=True, exist_ok=True)
    summary, ro = evaluate(distilled, task, runs, steps, seed=0)
    summary = write_report(distilled, task, summary, ro, out_dir, label)
    imitation = imitation_js(distilled, task, demos, seed=2)
    ex_a = rollout(expert, task, runs, steps, seed=0)
    ex_b = rollout(expert, task, runs, steps, seed=1)
    split_half = occupancy_js(ex_a.states, ex_b.states, task.size)
    js = occupancy_js(ro.states, ex_a.states, task.size)
    files = {}
    figures.occupancy(
        occupancy_histogram(demos.states, task.size),
        task,
        out_dir / "demo_occupancy.png",
        f"expert demonstrations: occupancy ({len(demos.states)} steps, thesis fig. 8)",
    )
    files["demo_occupancy"] = "demo_occupancy.png"
    figures.occupancy(
        [occupancy_histogram(ex_a.states, task.size), occupancy_histogram(ro.states, task.size)],
        task,
        out_dir / "occupancy_expert_vs_distilled.png",
        f"occupancy, {runs} runs x {steps} steps: JS {js:.4f} bits "
        f"(expert split-half {split_half:.4f})",
        ["A-CRL expert pi(s, lambda)", label],
    )
    files["occupancy_expert_vs_distilled"] = "occupancy_expert_vs_distilled.png"
    start = np.array([[5.0, 5.0]])
    traj = {
        "A-CRL expert": rollout(expert, task, 1, trajectory_steps, seed=7, starts=start),
        label: rollout(distilled, task, 1, trajectory_steps, seed=7, starts=start),
    }
    figures.trajectories(
        {k: v.states[:, 0, :] for k, v in traj.items()},
        task,
        out_dir / "trajectories.png",
        f"one {trajectory_steps}-step trajectory from (5, 5) (thesis fig. 10)",
    )
    files["trajectories"] = "trajectories.png"
    if history and "env_steps" in history[0]:
        figures.learning_curve(
            history, task, out_dir / "learning_curve.png", history[-1]["demo_split_half_js"]
        )
        files["learning_curve"] = "learning_curve.png"
    result = {
        "distilled": summary,
        "kind": distilled.kind,
        "imitation": imitation,
        "occupancy_js": js,
        "expert_split_half_js": split_half,
        "js_factor": JS_FACTOR,
        "meets_js_to_expert": bool(js <= JS_FACTOR * split_half),
        "meets_js": imitation["meets_js"],
        "meets_criterion": bool(summary["meets_criterion"] and imitation["meets_js"]),
        "trajectory_time_fraction": {
            k: dict(zip(task.region_names, v.time_fractions[0].tolist(), strict=True))
            for k, v in traj.items()
        },
        "files": files,
    }
    write_json(out_dir / "comparison.json", result)
    return result
