"""What exact occupancy matching buys: the tabular imitator pi(a|s) = rho_E(s, a) / rho_E(s).

    python bench/occupancy_bound.py --expert out/quick/expert.json [--grid 50] [--bins 16]
        [--policy out/quick/distilled.json ...]

GAIL's optimum is a memoryless policy whose state-action occupancy equals the expert's. This
builds that policy directly (``gail_trainer.distill.tabular``), counted over R x T expert steps
under Algorithm 2 (as in evaluation). It then evaluates the table with the distilled criterion
(100 runs x 5,000 steps, seed 0) and its occupancy JS to the expert against the expert's
split-half JS. The figures are what no function approximator and no adversarial training
can beat by matching occupancy alone. They are measured, not hard-coded.

How the runs move between the regions explains the rest: the expert's lambda sends it across
at regular intervals, a memoryless chain only as often as its rare leave-a-region choices add
up to. The last line gives the passages from one region to another per 1,000 steps, and the
steps outside the regions each took, for the expert, the table and each ``--policy`` (pi(s)
exports, evaluated the same way): a fit whose passages fall short of the table's mixes more
slowly than the memoryless bound allows. The line before it says why, for the memoryless ones:
the negative log-likelihood of the expert's directions at its steps outside every region (held
out from the table's count). Near the uniform log K, a policy wanders between the regions and
on its way in; the expert heads somewhere.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from acrl_policy.policy_file import PolicyFileError, load_policy
from acrl_sim.world import load_task_config
from gail_trainer.distill.tabular import direction_nll, tabular_imitator
from gail_trainer.report.evaluation import (
    distilled_criterion,
    evaluate,
    occupancy_js,
    passages,
    rollout,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--expert", required=True)
    ap.add_argument("--grid", type=int, default=50)
    ap.add_argument("--bins", type=int, default=16)
    ap.add_argument("--runs", type=int, default=400, help="expert runs counted into the table")
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument(
        "--policy", nargs="*", default=[], help="pi(s) exports to compare the passages of"
    )
    args = ap.parse_args()
    task = load_task_config(None)
    try:
        expert = load_policy(args.expert, task.num_regions)
        students = [(p, load_policy(p, task.num_regions)) for p in args.policy]
    except (OSError, PolicyFileError) as e:
        sys.exit(f"occupancy_bound: {e}")
    if not expert.is_expert or any(pol.is_expert for _, pol in students):
        sys.exit("occupancy_bound: --expert takes the A-CRL expert, --policy lambda-free policies")
    t0 = time.monotonic()
    ro = rollout(expert, task, args.runs, args.steps, seed=5, keep_actions=True)
    s, a = ro.states.reshape(-1, 2), ro.actions.reshape(-1, 2)
    g, k = args.grid, args.bins
    table = tabular_imitator(s, a, task, g, k)
    ev_t, ro_t = evaluate(table, task, 100, 5000, seed=0, criterion=distilled_criterion(task))
    ev_e, ro_e = evaluate(expert, task, 100, 5000, seed=0)
    ro_e1 = rollout(expert, task, 100, 5000, seed=1)
    split = occupancy_js(ro_e.states, ro_e1.states, task.size)
    js = occupancy_js(ro_t.states, ro_e.states, task.size)
    print(
        f"table from {len(s)} expert steps ({g}x{g} cells, {k} bins) in "
        f"{time.monotonic() - t0:.1f} s"
    )
    for label, ev in (("expert", ev_e), ("tabular occupancy imitator", ev_t)):
        print(
            f"  {label}: "
            + ", ".join(
                f"{n} mean {r['mean']:.4f} worst {r['worst']:.4f}" for n, r in ev["regions"].items()
            )
            + f"  criterion {'met' if ev['meets_criterion'] else 'NOT met'}"
        )
    print(
        f"  occupancy JS table vs expert {js:.5f} bits; expert split-half {split:.5f} "
        f"(limit 2x = {2 * split:.5f})"
    )
    # why the worst run fails: how long a visit to a region lasts, and how regular it is
    for label, r in (("expert", ro_e.rewards), ("table", ro_t.rewards)):
        d = visit_lengths(r[:, :, 0])
        print(
            f"  {label}: {len(d) / r.shape[1]:.1f} visits to {task.region_names[0]} per "
            f"5,000-step run, {d.mean():.0f} steps on average, sd {d.std():.0f}, "
            f"longest {d.max()}"
        )
    rows = [("expert", ro_e.rewards), ("table", ro_t.rewards)]
    for path, pol in students:
        ev_p, ro_p = evaluate(pol, task, 100, 5000, seed=0, criterion=distilled_criterion(task))
        means = ", ".join(f"{n} {r['mean']:.4f}" for n, r in ev_p["regions"].items())
        print(f"  {path}: mean {means}")
        rows.append((path, ro_p.rewards))
    held = rollout(expert, task, 100, 5000, seed=2, keep_actions=True)
    hs, ha = held.states.reshape(-1, 2), held.actions.reshape(-1, 2)
    out = ~held.rewards.reshape(-1, task.num_regions).astype(bool).any(axis=1)
    memoryless = [
        (p, pol)
        for p, pol in students
        if pol.metadata["architecture"]["type"] == "categorical_direction_mlp"
    ]
    nll = [("table", table), *memoryless]
    print(
        f"direction NLL of the expert's {out.sum()} steps outside every region, memoryless "
        f"categorical policies (nats; uniform {np.log(k):.2f}): "
        + ", ".join(f"{p} {direction_nll(pol, hs[out], ha[out]).mean():.3f}" for p, pol in nll)
    )
    cells = []
    for label, r in rows:
        transit = passages(r)
        mean = f"{transit.mean():.1f}" if len(transit) else "-"
        cells.append(f"{label} {1000 * len(transit) / r[..., 0].size:.2f} ({mean} steps)")
    print("passages between regions per 1,000 steps (mean steps outside): " + ", ".join(cells))


def visit_lengths(inside: np.ndarray) -> np.ndarray:
    """Lengths of the maximal stretches of consecutive steps inside, over runs ``(T, R)``."""
    out = []
    for col in inside.T.astype(np.int8):
        edges = np.diff(np.concatenate([[0], col, [0]]))
        out.append(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1))
    return np.concatenate(out)


if __name__ == "__main__":
    main()
