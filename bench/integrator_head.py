"""The integrator policy's head against its imitation limit: one recipe on a task job's saved
expert and demos, round by round.

    python bench/integrator_head.py --out out/diff_drive [--task diff_drive] [--rounds 11]
        [--batch 4096] [--hidden 128x128] [--epochs 10] [--heads 1]
        [--start-runs 0] [--start-steps 32] [--jacobian-weight 0]

The memory is fitted as the job fits it (``integrator.fit_memory``), and the head is trained as
``integrator.train_integrator`` trains it, on the same seeds: with the defaults every round's
imitation JS is the job's own. The options are the levers measured against it
(``docs/experiments/2026-12-21-diff-drive-imitation-levers.md``):

* ``--batch``, ``--hidden`` (``AxB`` or ``AxBxC``), ``--epochs`` (per round);
* ``--heads E``: E heads from different seeds on the same data, exported as one MLP whose
  pre-tanh output is their mean (their hidden layers side by side, block-diagonal);
* ``--start-runs R --start-steps S``: every DAgger round also labels R runs of the student's
  first S steps (the start transients, 0.3 % of the demos' pairs);
* ``--jacobian-weight W``: Sobolev training, the squared error of the head's derivative along
  a random direction of the continuous inputs against the expert's, weighted by W.

After every round: the imitation JS against its limit, and the action error on that round's
DAgger runs (the student's own deterministic runs, labelled by the expert): the larger of the
two action components on the [-1, 1] scale, rms over all steps and over the run's parts
[0, 10), [10, 100), [100, 500) and [500, T). The last line is ``integrator head: best JS J at
round R (limit L), late-run rms E at the last round, T s of training``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from acrl_policy.task_policy import load_task_policy
from acrl_sim.tasks.registry import load_task
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.task_pipeline import distill, integrator
from gail_trainer.task_pipeline.learners import EVAL_SEED
from gail_trainer.threads import set_threads

#: the parts of a run the action error is split by (steps)
PARTS = (0, 10, 100, 500)


def merged(heads: list[torch.nn.Sequential]) -> torch.nn.Sequential:
    """One MLP whose pre-tanh output is the mean of ``heads``' (same depths)."""
    lins = [[m for m in h if isinstance(m, torch.nn.Linear)] for h in heads]
    layers: list[torch.nn.Module] = []
    for i in range(len(lins[0])):
        last = i == len(lins[0]) - 1
        ws, bs = [ls[i].weight for ls in lins], [ls[i].bias for ls in lins]
        if i == 0:
            w, b = torch.cat(ws), torch.cat(bs)
        elif not last:
            w, b = torch.block_diag(*ws), torch.cat(bs)
        else:
            w, b = torch.cat(ws, dim=1) / len(heads), sum(bs) / len(heads)
        lin = torch.nn.Linear(w.shape[1], w.shape[0])
        with torch.no_grad():
            lin.weight.copy_(w)
            lin.bias.copy_(b)
        layers += [lin] if last else [lin, torch.nn.ReLU()]
    return torch.nn.Sequential(*layers)


class Teacher:
    """The input Jacobian of the expert's mean action (tanh scale), in float64, at the head's
    inputs ``[features, lambda / lambda_scale]`` (lambda clipped as the labels clip it)."""

    def __init__(self, expert, task, k: int) -> None:
        self.layers = [(torch.tensor(w), torch.tensor(b)) for w, b in expert._layers]
        self.mu = tuple(torch.tensor(a) for a in expert._mu)
        self.k = k
        self.lmax = torch.tensor(np.asarray(task.spec.lambda_max, float) / task.spec.lambda_scale)

    def jacobians(self, x: torch.Tensor, chunk: int = 65536) -> torch.Tensor:
        jacs = []
        for s in range(0, len(x), chunk):
            z = x[s : s + chunk].double().clone()
            z[:, self.k :] = torch.minimum(z[:, self.k :], self.lmax)
            h, masks = z, []
            for w, b in self.layers:
                pre = h @ w + b
                masks.append((pre > 0).double())
                h = pre * masks[-1]
            t = torch.tanh(h @ self.mu[0] + self.mu[1])
            j = self.mu[0].T.unsqueeze(0) * (1 - t * t).unsqueeze(-1)  # (N, actions, width)
            for (w, _), mask in zip(reversed(self.layers), reversed(masks), strict=True):
                j = (j * mask.unsqueeze(1)) @ w.T
            jacs.append(j.float())
        return torch.cat(jacs)


def value_and_tangent(head: torch.nn.Sequential, x: torch.Tensor, v: torch.Tensor):
    """tanh(head(x)) and its derivative along ``v`` (forward mode through the ReLU MLP)."""
    lins = [m for m in head if isinstance(m, torch.nn.Linear)]
    h, t = x, v
    for i, lin in enumerate(lins):
        h, t = lin(h), t @ lin.weight.T
        if i < len(lins) - 1:
            on = (h > 0).float()
            h, t = h * on, t * on
    out = torch.tanh(h)
    return out, t * (1 - out * out)


def errors(net: torch.nn.Sequential, x: torch.Tensor, y: torch.Tensor, runs: int):
    """rms of the larger action error over all steps and by :data:`PARTS` of the run."""
    with torch.no_grad():
        e = (torch.tanh(net(x)) - y).abs().max(dim=1).values.numpy()
    t = np.arange(len(e)) // runs
    edges = (*PARTS, t.max() + 1)
    spans = zip(edges, edges[1:], strict=False)
    rms = [float(np.sqrt(np.mean(e[(t >= a) & (t < b)] ** 2))) for a, b in spans]
    return float(np.sqrt(np.mean(e**2))), rms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", required=True, help="a task job's folder (expert.json, demos.npz)")
    ap.add_argument("--task", default="diff_drive")
    ap.add_argument("--rounds", type=int, default=None, help="default: the profile's")
    ap.add_argument("--batch", type=int, default=integrator.BATCH)
    ap.add_argument("--hidden", default=None, help="AxB...; default: the profile's")
    ap.add_argument("--epochs", type=int, default=None, help="per round; default: the profile's")
    ap.add_argument("--heads", type=int, default=1)
    ap.add_argument("--start-runs", type=int, default=0)
    ap.add_argument("--start-steps", type=int, default=32)
    ap.add_argument("--jacobian-weight", type=float, default=0.0)
    args = ap.parse_args()
    task = load_task(args.task, None)
    cfg = load_profile(config_dir() / "task_pipeline.yaml", "default", [])
    set_threads(cfg["torch_threads"])
    rounds = cfg["integrator_rounds"] if args.rounds is None else args.rounds
    epochs = args.epochs or cfg["integrator_epochs"]
    hidden = [int(h) for h in args.hidden.split("x")] if args.hidden else cfg["integrator_hidden"]
    out = Path(args.out)
    missing = [n for n in ("expert.json", "demos.npz") if not (out / n).is_file()]
    if missing:
        ap.error(f"{out}: no {' or '.join(missing)} (run the task job first: ./run.sh --task …)")
    expert = load_task_policy(out / "expert.json", task)
    demo, ref = distill.load_demos(out / "demos.npz")
    memory, _ = integrator.fit_memory(task, demo.features, demo.lambdas)
    x, y = integrator._pairs(memory, demo.features, distill.targets(task, demo))
    k, steps, n = len(task.feature_names), demo.features.shape[0], len(x)
    teacher = Teacher(expert, task, k) if args.jacobian_weight else None
    jac = teacher.jacobians(x) if teacher else None
    # the derivative is taken along the continuous inputs (not the region indicators)
    along = torch.tensor(
        [not f.startswith("in_") for f in task.feature_names] + [True] * (x.shape[1] - k)
    )
    heads, opts, scheds, gens = [], [], [], []
    for e in range(args.heads):
        torch.manual_seed(cfg["seed"] + e)
        heads.append(distill._mlp(x.shape[1], list(hidden), task.action_dim))
        opts.append(torch.optim.Adam(heads[-1].parameters(), lr=cfg["integrator_lr"]))
        scheds.append(
            torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(
                opts[-1], T_0=epochs * -(-n // args.batch), eta_min=0.01 * cfg["integrator_lr"]
            )
        )
        gens.append(torch.Generator().manual_seed(cfg["seed"] + e))
    rows, train_s = [], 0.0
    for rnd in range(rounds + 1):
        t0 = time.monotonic()
        for head, opt, sched, gen in zip(heads, opts, scheds, gens, strict=True):
            for _ in range(epochs):
                order = torch.randperm(len(x), generator=gen)[:n]
                for start in range(0, n, args.batch):
                    idx = order[start : start + args.batch]
                    if teacher is None:
                        loss = ((torch.tanh(head(x[idx])) - y[idx]) ** 2).mean()
                    else:
                        v = torch.randn(len(idx), x.shape[1], generator=gen) * along
                        o, dv = value_and_tangent(head, x[idx], v)
                        want = torch.einsum("nai,ni->na", jac[idx], v)
                        loss = ((o - y[idx]) ** 2).mean()
                        loss = loss + args.jacobian_weight * ((dv - want) ** 2).mean()
                    opt.zero_grad()
                    loss.backward()
                    opt.step()
                    sched.step()
        train_s += time.monotonic() - t0
        net = heads[0] if len(heads) == 1 else merged(heads)
        pol = integrator._export(memory, net, task)
        imit = distill.imitation(pol, task, ref, cfg["deterministic"], EVAL_SEED + 2500 + rnd)
        runs = cfg["dagger_runs"]
        dx, dy = integrator._pairs(
            memory,
            *distill.dagger_round(pol, expert, task, runs, steps, distill.DAGGER_SEED + 3000 + rnd),
        )
        rms, parts = errors(net, dx, dy, runs)
        row = {
            "round": rnd,
            "imitation_js": imit["js"],
            "limit": imit["limit"],
            "rms": round(rms, 5),
            "rms_by_part": [round(p, 5) for p in parts],
            "train_s": round(train_s, 1),
        }
        if len(heads) > 1:
            row["rms_each_head"] = [round(errors(h, dx, dy, runs)[0], 5) for h in heads]
        print(json.dumps(row), flush=True)
        rows.append(row)
        x, y = torch.cat([x, dx]), torch.cat([y, dy])
        if jac is not None:
            jac = torch.cat([jac, teacher.jacobians(dx)])
        if args.start_runs:
            sx, sy = distill.dagger_round(
                pol,
                expert,
                task,
                args.start_runs,
                args.start_steps,
                distill.DAGGER_SEED + 5000 + rnd,
            )
            sx, sy = integrator._pairs(memory, sx, sy)
            x, y = torch.cat([x, sx]), torch.cat([y, sy])
            if jac is not None:
                jac = torch.cat([jac, teacher.jacobians(sx)])
    best = min(rows, key=lambda r: r["imitation_js"])
    print(
        f"integrator head: best JS {best['imitation_js']:.4f} at round {best['round']} "
        f"(limit {best['limit']:.4f}), late-run rms {rows[-1]['rms_by_part'][-1]:.4f} at the "
        f"last round, {train_s:.0f} s of training"
    )


if __name__ == "__main__":
    main()
