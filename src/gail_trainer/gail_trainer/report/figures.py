"""The thesis's figures (matplotlib, PNG), each readable without its caption. No ROS imports.

* :func:`action_field` -- fig. 5 (expert, one panel per lambda) and fig. 9 (distilled).
* :func:`lambda_traces` -- fig. 6: running averages over one run, instant values at the end.
* :func:`constraint_satisfaction` -- figs. 7 and 11: running time fraction per region over R
  runs, the mean line and the band down to the worst run, the requirement drawn.
* :func:`occupancy` -- fig. 8: the state-visitation heatmap of the demonstrations.
* :func:`trajectories` -- fig. 10: one long trajectory per policy, side by side.
* :func:`learning_curve` -- GAIL: time fraction and occupancy JS against env steps.
* :func:`expert_curve` -- the expert's evaluations during training: fraction and final lambda.
* :func:`per_run_fractions` -- every run's time fraction per region, one column per policy:
  in expectation versus per run.
* :func:`memory_probe` -- a recurrent policy: lambda of Algorithm 2 along a run and its linear
  readout from the policy's hidden state (in place of fig. 9, which needs pi(s)).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from acrl_policy.policy_file import Policy  # noqa: E402
from acrl_sim.world import TaskConfig  # noqa: E402

COLORS = ["tab:red", "tab:blue", "tab:green", "tab:orange", "tab:purple"]


def _color(i: int) -> str:
    return COLORS[i % len(COLORS)]


def draw_regions(ax, task: TaskConfig) -> None:
    for i, reg in enumerate(task.regions):
        ax.add_patch(Circle(reg.center, reg.radius, color=_color(i), alpha=0.18, lw=0))
        ax.add_patch(Circle(reg.center, reg.radius, fill=False, color=_color(i), lw=1.5))
        ax.annotate(
            f"{reg.name} (c={reg.requirement:g})",
            reg.center,
            ha="center",
            va="center",
            fontsize=8,
            color=_color(i),
        )
    ax.set_xlim(0, task.size)
    ax.set_ylim(0, task.size)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")


def _save(fig, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def action_field(
    policy: Policy,
    task: TaskConfig,
    path: str | Path,
    lambdas: Sequence[Sequence[float]] | None = None,
    grid: int = 15,
    title: str | None = None,
) -> Path:
    """Mean action directions on a grid; one panel per lambda for an expert."""
    xs = (np.arange(grid) + 0.5) * task.size / grid
    gx, gy = np.meshgrid(xs, xs)
    states = np.stack([gx.ravel(), gy.ravel()], axis=1)
    panels = list(lambdas) if policy.is_expert else [None]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.2 * len(panels), 4.4), squeeze=False)
    for ax, lam in zip(axes[0], panels, strict=True):
        lam_b = None if lam is None else np.tile(np.asarray(lam, dtype=float), (len(states), 1))
        if policy.metadata["architecture"]["type"] == "categorical_direction_mlp":
            a = mean_direction(policy, states)  # arrow length: how decided the policy is
        else:
            a = policy.act(states, lam_b, deterministic=True)
        draw_regions(ax, task)
        ax.quiver(
            states[:, 0],
            states[:, 1],
            a[:, 0],
            a[:, 1],
            angles="xy",
            scale_units="xy",
            scale=1.6,
            width=0.004,
            color="k",
        )
        if lam is None:
            ax.set_title("E[a | s] of pi(s) (length 1: deterministic)")
        else:
            ax.set_title("lambda = (" + ", ".join(f"{v:g}" for v in lam) + ")")
    fig.suptitle(title or f"{policy.kind} policy: action field (mean direction)")
    return _save(fig, path)


def lambda_traces(lambdas: np.ndarray, task: TaskConfig, path: str | Path, last: int = 200) -> Path:
    """``lambdas (T, m)`` of one run: running averages (left), the last ``last`` steps (right)."""
    lam = np.asarray(lambdas, dtype=np.float64)
    t = np.arange(1, len(lam) + 1)
    running = np.cumsum(lam, axis=0) / t[:, None]
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    for i, name in enumerate(task.region_names):
        a1.plot(t, running[:, i], color=_color(i), label=f"lambda {name}")
        a2.plot(t[-last:], lam[-last:, i], color=_color(i), label=f"lambda {name}")
    a1.set_title(f"running average of lambda over one run of {len(lam)} steps")
    a2.set_title(f"instant lambda, last {last} steps")
    for ax in (a1, a2):
        ax.set_xlabel("step")
        ax.set_ylabel("lambda")
        ax.legend()
        ax.grid(alpha=0.3)
    return _save(fig, path)


def constraint_satisfaction(
    running: np.ndarray, task: TaskConfig, path: str | Path, title: str
) -> Path:
    """``running (T, R, m)`` running fractions: mean line, band to the worst run, requirement."""
    t = np.arange(1, running.shape[0] + 1)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for i, name in enumerate(task.region_names):
        mean = running[:, :, i].mean(axis=1)
        worst = running[:, :, i].min(axis=1)
        ax.plot(t, mean, color=_color(i), label=f"{name}: mean over {running.shape[1]} runs")
        ax.fill_between(
            t, worst, mean, color=_color(i), alpha=0.25, label=f"{name}: down to the worst run"
        )
        ax.axhline(
            task.requirements[i],
            color=_color(i),
            ls="--",
            lw=1,
            label=f"{name}: requirement {task.requirements[i]:g}",
        )
    ax.set_ylim(0, 1)
    ax.set_xlabel("step")
    ax.set_ylabel("fraction of time in region so far")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def comparison_bars(
    summaries: dict[str, dict], task: TaskConfig, path: str | Path, title: str
) -> Path:
    """Mean and worst-run time fraction per region for several policies, side by side."""
    names = list(summaries)
    fig, ax = plt.subplots(figsize=(7, 4))
    width = 0.8 / max(1, len(names))
    for j, label in enumerate(names):
        regs = summaries[label]["regions"]
        x = np.arange(task.num_regions) + j * width
        means = [regs[n]["mean"] for n in task.region_names]
        worst = [regs[n]["worst"] for n in task.region_names]
        ax.bar(x, means, width, label=f"{label}: mean", alpha=0.8)
        ax.scatter(x, worst, color="k", marker="v", zorder=3, label="worst run" if j == 0 else None)
    for i, c in enumerate(task.requirements):
        ax.hlines(c, i - 0.1, i + 0.9, color="k", ls="--", lw=1)
    ax.set_xticks(np.arange(task.num_regions) + 0.4 - width / 2)
    ax.set_xticklabels(task.region_names)
    ax.set_ylabel("time fraction")
    ax.set_ylim(0, 1)
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _save(fig, path)


def mean_direction(policy: Policy, states: np.ndarray) -> np.ndarray:
    """E[a | s] of a categorical direction policy (bins uniform in angle): length <= 1."""
    p = policy.direction_probabilities(policy.observe(states))
    k = p.shape[1]
    centre = (np.arange(k) + 0.5) * 2 * np.pi / k
    shrink = np.sinc(1.0 / k)  # mean of a unit vector uniform over a bin of width 2 pi / k
    return shrink * np.stack([p @ np.cos(centre), p @ np.sin(centre)], axis=1)


def occupancy(
    hist: np.ndarray, task: TaskConfig, path: str | Path, title: str, ax_titles=None
) -> Path:
    """Heatmap(s) of visitation histograms ``(bins, bins)`` (index ``[ix, iy]``), side by side."""
    hists = hist if isinstance(hist, list) else [hist]
    fig, axes = plt.subplots(1, len(hists), figsize=(4.6 * len(hists), 4.4), squeeze=False)
    vmax = max(float(h.max()) for h in hists)
    for j, (ax, h) in enumerate(zip(axes[0], hists, strict=True)):
        im = ax.imshow(
            h.T, origin="lower", extent=(0, task.size, 0, task.size), cmap="viridis", vmax=vmax
        )
        draw_regions(ax, task)
        if ax_titles:
            ax.set_title(ax_titles[j])
        fig.colorbar(im, ax=ax, fraction=0.046, label="fraction of steps per cell")
    fig.suptitle(title)
    return _save(fig, path)


def trajectories(
    paths: dict[str, np.ndarray], task: TaskConfig, path: str | Path, title: str
) -> Path:
    """One trajectory ``(T, 2)`` per labelled policy, side by side, coloured by time."""
    fig, axes = plt.subplots(1, len(paths), figsize=(4.6 * len(paths), 4.4), squeeze=False)
    for ax, (label, xy) in zip(axes[0], paths.items(), strict=True):
        draw_regions(ax, task)
        t = np.linspace(0, 1, len(xy))
        ax.scatter(xy[:, 0], xy[:, 1], c=t, s=0.3, cmap="viridis", alpha=0.5)
        ax.plot(xy[:200, 0], xy[:200, 1], "k-", lw=0.6, label="first 200 steps")
        ax.set_title(f"{label}: {len(xy)} steps")
        ax.legend(loc="upper right", fontsize=7)
    fig.suptitle(title)
    return _save(fig, path)


def _fraction_curves(ax, history: list[dict], task: TaskConfig, xlabel: str) -> np.ndarray:
    """Mean and worst-run time fraction per region against env steps, the requirements drawn."""
    steps = np.array([h["env_steps"] for h in history])
    for i, reg in enumerate(task.regions):
        ax.plot(
            steps,
            [h[f"{reg.name}_mean"] for h in history],
            "-o",
            ms=3,
            color=_color(i),
            label=f"{reg.name} mean",
        )
        ax.plot(
            steps,
            [h[f"{reg.name}_worst"] for h in history],
            "--",
            color=_color(i),
            label=f"{reg.name} worst run",
        )
    for i, reg in enumerate(task.regions):
        ax.axhline(reg.requirement, color=_color(i), lw=0.8, ls=":", label=f"c {reg.name}")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("time fraction")
    ax.legend(fontsize=7)
    return steps


def learning_curve(
    history: list[dict], task: TaskConfig, path: str | Path, split_half_js: float
) -> Path:
    """GAIL's periodic evaluations: time fraction (mean, worst) per region and JS to the demos."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    steps = _fraction_curves(a1, history, task, "learner env steps")
    a2.semilogy(
        steps,
        [max(h["js_to_demos"], 1e-6) for h in history],
        "-o",
        ms=3,
        color="k",
        label="JS(learner, demos)",
    )
    a2.axhline(split_half_js, color="tab:green", ls="--", label="demo split-half JS")
    a2.axhline(2 * split_half_js, color="tab:green", ls=":", label="2 x split-half")
    a2.set_xlabel("learner env steps")
    a2.set_ylabel("JS divergence (bits)")
    a2.legend(fontsize=7)
    fig.suptitle("GAIL learning curve (step 0: after the warm start)")
    return _save(fig, path)


def expert_curve(
    history: list[dict], task: TaskConfig, path: str | Path, exported_at: int | None
) -> Path:
    """The expert's evaluations during training (each R runs x T steps under Algorithm 2): time
    fraction per region and the mean final lambda, with the exported evaluation marked. Past
    convergence the fraction sits at c_i - lambda_T / (eta T), just below c_i."""
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 3.8))
    steps = _fraction_curves(a1, history, task, "env steps")
    lo = min(min(h[f"{r.name}_worst"] for h in history[len(history) // 2 :]) for r in task.regions)
    a1.set_ylim(max(0.0, lo - 0.1), None)
    for i, reg in enumerate(task.regions):
        a2.semilogy(
            steps,
            [max(h[f"{reg.name}_lambda_final_mean"], 1e-3) for h in history],
            "-o",
            ms=3,
            color=_color(i),
            label=f"{reg.name} mean final lambda",
        )
    a2.set_xlabel("env steps")
    a2.set_ylabel("lambda at the end of a run")
    a2.legend(fontsize=7)
    if exported_at is not None:
        for ax in (a1, a2):
            ax.axvline(exported_at, color="k", lw=0.8, ls="-.", label="exported")
        a1.legend(fontsize=7)
    fig.suptitle("A-CRL expert training: the evaluations (the exported one marked)")
    return _save(fig, path)


def per_run_fractions(
    summaries: dict[str, dict], task: TaskConfig, path: str | Path, title: str
) -> Path:
    """Each policy's per-run time fractions (evaluation summaries with ``per_run``), one panel
    per region: a dot per run, the mean as a bar, the requirement and c_i - 0.01 drawn."""
    fig, axes = plt.subplots(
        1,
        task.num_regions,
        figsize=(3.2 + 1.3 * len(summaries) * task.num_regions, 4.2),
        squeeze=False,
    )
    rng = np.random.default_rng(0)  # horizontal jitter of the dots only
    labels = list(summaries)
    for i, (ax, reg) in enumerate(zip(axes[0], task.regions, strict=True)):
        for j, label in enumerate(labels):
            r = summaries[label]["regions"][reg.name]
            v = np.asarray(r["per_run"])
            ax.scatter(j + rng.uniform(-0.25, 0.25, len(v)), v, s=6, alpha=0.5, color=_color(i))
            ax.hlines(r["mean"], j - 0.35, j + 0.35, color="k", lw=2)
            ax.annotate(
                f"worst {r['worst']:.2f}",
                (j, min(v.min(), 0.95)),
                xytext=(0, -11),
                textcoords="offset points",
                ha="center",
                fontsize=7,
            )
        ax.axhline(reg.requirement, color="k", ls="--", lw=0.8, label=f"c = {reg.requirement:g}")
        ax.axhline(reg.requirement - 0.01, color="gray", ls=":", lw=0.8, label="c - 0.01")
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels(labels, rotation=25, ha="right", fontsize=8)
        ax.set_ylim(-0.05, 1)
        ax.set_title(f"{reg.name}: a dot per run, bar = mean")
        ax.set_ylabel("time fraction of the run")
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title)
    return _save(fig, path)


def memory_probe(probe: dict, task: TaskConfig, path: str | Path) -> Path:
    """lambda_t of Algorithm 2 along one held-out run against the linear readout of the
    recurrent policy's hidden state (``evaluation.memory_probe``), with the readout's R^2."""
    tr = probe["trace"]
    t = np.asarray(tr["step"])
    fig, ax = plt.subplots(figsize=(8, 3.8))
    for i, name in enumerate(task.region_names):
        r2 = probe["regions"][name]["r2"]
        ax.plot(t, tr["lambda"][i], color=_color(i), lw=1.2, label=f"lambda {name} (Algorithm 2)")
        ax.plot(
            t,
            tr["readout"][i],
            color=_color(i),
            lw=0.8,
            ls="--",
            label=f"linear readout of the memory, R^2 {r2:.3f}",
        )
    ax.set_xlabel("step")
    ax.set_ylabel("lambda")
    ax.set_title("what the recurrent policy's memory holds: lambda, never given to it")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    return _save(fig, path)
