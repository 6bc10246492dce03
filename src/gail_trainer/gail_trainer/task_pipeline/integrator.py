"""A lambda-free recurrent policy whose memory can hold what lambda holds: rectified linear
integrator units and an MLP head (``integrator_mlp`` in the policy file). No ROS.

**Why.** Under Algorithm 2 with T_0 = 1, lambda_(t+1) = max(0, lambda_t - eta (r_t - c)), and
r_t is a function of s_(t+1). Where the task's constraint rewards are linear in its features
(``diff_drive``: the dock and hazard indicators), lambda_t is exactly an integrator unit
``m_t = max(0, U m_(t-1) + W x_t + b)`` over the features seen so far, where a GRU, whose
gated state saturates, can only approximate it over a long run (the measurements:
``docs/tasks.md``).

**Memory** (one unit per constraint): fitted by least squares to the lambda the expert acted
on in the demos (scaled by the task's ``lambda_scale``), a privileged target of training only:
the policy never receives lambda, c or eta. Unit i regresses lambda_(i,t) on
``[lambda_(t-1), x_t, 1]`` over the steps where lambda_(i,t) > 0 (the others are the clip at 0).
The fit is reported: its residual, and the memory run from step 0 on the demos' features alone
against the demos' lambda (``memory_rms``). Where the rewards are not linear in the features, or
T_0 > 1, the units are an approximation and these figures say how good.

**Head**: an MLP over ``[x_t, m_t]`` fitted by mean squared error to the expert's mean action
(scaled to [-1, 1]) at the demos' states, with ``m_t`` the fitted memory's own value along each
run (as at execution), by Adam with a cosine learning rate from ``integrator_lr`` to 1 % of it
within every round. After every ``integrator_epochs`` epochs, a round: the policy is judged
under the expert's per-run criterion with the objective at its floor, confirmed on fresh seeds,
and by its imitation JS against its limit (:func:`distill.imitation`). Training stops at the
first round that meets all three (a task without a top view has no imitation JS: the first
confirmed round); else, given the expert, ``dagger_runs`` runs of the student are labelled with
the expert's action at Algorithm 2's lambda along them and added. A round outside its
imitation limit is not evaluated further (the criterion's two evaluations, 2 x ``eval_runs``
runs, cost about what the JS and a DAgger round cost together). If no round meets the limit
within ``integrator_rounds`` rounds, the rounds are judged in order of their JS and the first
confirmed one is exported (else the last): the confirmed round of least imitation JS.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from acrl_policy.policy_file import Policy
from acrl_policy.task_policy import make_task_policy
from acrl_sim.tasks.api import Task
from acrl_sim.world import ConfigError
from gail_trainer.task_pipeline import distill
from gail_trainer.task_pipeline.evaluate import TaskRollout
from gail_trainer.threads import set_threads

#: pairs per gradient step of the head
BATCH = 4096


def fit_memory(
    task: Task, features: np.ndarray, lambdas: np.ndarray
) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """Least-squares integrator units from runs' features ``(T, R, k)`` and the lambda in force
    ``(T, R, m)``: the weights and the fit's figures (see the module)."""
    m, k = task.num_constraints, features.shape[-1]
    lam = lambdas.astype(np.float64) / task.spec.lambda_scale
    x = features.astype(np.float64)
    a = np.concatenate([lam[:-1], x[1:], np.ones(lam[1:].shape[:-1] + (1,))], axis=-1)
    a, y = a.reshape(-1, m + k + 1), lam[1:].reshape(-1, m)
    u, w, b = np.zeros((m, m)), np.zeros((m, k)), np.zeros(m)
    worst = 0.0
    for i in range(m):
        active = y[:, i] > 0
        if active.sum() <= m + k:  # a multiplier (almost) never off 0: the unit stays at 0
            continue
        sol, *_ = np.linalg.lstsq(a[active], y[active, i], rcond=None)
        u[i], w[i], b[i] = sol[:m], sol[m : m + k], sol[-1]
        worst = max(worst, float(np.sqrt(np.mean((a[active] @ sol - y[active, i]) ** 2))))
    weights = {"memory.weight_hh": u, "memory.weight_ih": w, "memory.bias": b}
    err = run_memory(weights, x) - lam
    return weights, {"fit_rms": worst, "memory_rms": float(np.sqrt(np.mean(err**2)))}


def run_memory(weights: dict[str, np.ndarray], features: np.ndarray) -> np.ndarray:
    """The units along runs from their step 0 (``(T, R, m)``, 0 at step 0), as
    :meth:`Policy.integrator_step` advances them."""
    u, w, b = (weights[n] for n in ("memory.weight_hh", "memory.weight_ih", "memory.bias"))
    out = np.zeros(features.shape[:-1] + (len(b),))
    for t in range(1, len(features)):
        out[t] = np.maximum(out[t - 1] @ u.T + features[t] @ w.T + b, 0.0)
    return out


def _export(memory: dict[str, np.ndarray], head: torch.nn.Sequential, task: Task) -> Policy:
    weights, hidden = distill.mlp_weights(head)
    arch = {
        "type": "integrator_mlp",
        "activation": "relu",
        "memory_size": int(len(memory["memory.bias"])),
        "obs_dim": len(task.feature_names),
        "hidden": hidden,
    }
    return make_task_policy("recurrent", task, arch, {**memory, **weights})


def _pairs(memory: dict[str, np.ndarray], features: np.ndarray, labels: np.ndarray):
    """The head's inputs ``[x_t, m_t]`` and targets, flattened over steps and runs."""
    mem = run_memory(memory, features.astype(np.float64))
    x = np.concatenate([features, mem], axis=-1).astype(np.float32)
    return torch.from_numpy(x.reshape(-1, x.shape[-1])), torch.from_numpy(
        labels.reshape(-1, labels.shape[-1]).astype(np.float32)
    )


def train_integrator(
    task: Task,
    demo: TaskRollout,
    cfg: dict[str, Any],
    expert: Policy | None = None,
    ref: np.ndarray | None = None,
) -> tuple[Policy, dict]:
    """The memory by least squares, then the head by BC with DAgger rounds (see the module)."""
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    t0 = time.monotonic()
    memory, fit = fit_memory(task, demo.features, demo.lambdas)
    print(
        f"[integrator] memory: fit residual {fit['fit_rms']:.2e}, along the demos "
        f"{fit['memory_rms']:.2e} (rms, lambda / lambda_scale)",
        flush=True,
    )
    x, y = _pairs(memory, demo.features, distill.targets(task, demo))
    steps, n = demo.features.shape[0], len(x)
    head = distill._mlp(x.shape[1], list(cfg["integrator_hidden"]), task.action_dim)
    opt = torch.optim.Adam(head.parameters(), lr=cfg["integrator_lr"])
    # a cosine from integrator_lr to 1 % of it within every round, restarted at each round's
    # new data (the recipe measured against others: docs/tasks.md, stage 5)
    batches = cfg["integrator_epochs"] * -(-n // BATCH)
    sched = torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(
        opt, T_0=batches, eta_min=0.01 * cfg["integrator_lr"]
    )
    floor = distill.objective_floor(expert, task, cfg)
    gen = torch.Generator().manual_seed(cfg["seed"])
    history: list[dict[str, Any]] = []
    unjudged: list[tuple[float, int, Policy]] = []  # rounds outside the imitation limit
    chosen: tuple[int, Policy] | None = None
    epochs = 0
    for rnd in range(cfg["integrator_rounds"] + 1):
        total = 0.0
        for _ in range(cfg["integrator_epochs"]):
            # an epoch: as many pairs as the demos have, drawn from all the data
            order, total = torch.randperm(len(x), generator=gen)[:n], 0.0
            for start in range(0, n, BATCH):
                idx = order[start : start + BATCH]
                loss = ((torch.tanh(head(x[idx])) - y[idx]) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                sched.step()
                total += loss.item() * len(idx)
            epochs += 1
        pol = _export(memory, head, task)
        row: dict[str, Any] = {
            "round": rnd,
            "epoch": epochs,
            "mse": round(total / n, 6),
            "pairs": len(x),
            **distill._judge(pol, task, cfg, "recurrent", ref, 2000 + rnd, floor, True),
            "wall_s": round(time.monotonic() - t0, 1),
        }
        _say(row)
        history.append(row)
        if row["confirmed"]:  # within its imitation limit (if any) and confirmed: the stop
            chosen = (rnd, pol)
            break
        if row.get("judged") is False:
            unjudged.append((row["imitation_js"], rnd, pol))
        if rnd < cfg["integrator_rounds"] and expert is not None and cfg["dagger_runs"]:
            fx, fy = _pairs(
                memory,
                *distill.dagger_round(
                    pol, expert, task, cfg["dagger_runs"], steps, distill.DAGGER_SEED + 3000 + rnd
                ),
            )
            x, y = torch.cat([x, fx]), torch.cat([y, fy])
    imitated = chosen is not None
    if not imitated:  # the round of least JS whose criterion is confirmed
        for _, r, p in sorted(unjudged, key=lambda c: c[:2]):
            history[r].pop("judged")
            history[r].update(distill.criterion_row(p, task, cfg, "recurrent", 2000 + r, floor))
            _say(history[r])
            if history[r]["confirmed"]:
                chosen = (r, p)
                break
    exported_round, exported = chosen if chosen is not None else (rnd, pol)
    report = {
        "learner": "integrator memory (least squares) + MLP head (BC)"
        + (" with DAgger" if expert is not None and cfg["dagger_runs"] else ""),
        "memory_fit": {k: float(f"{v:.3e}") for k, v in fit.items()},
        "epochs": history,
        "stopped_at_criterion": chosen is not None,
        "imitation_met": imitated,
        "exported_round": exported_round,
        "wall_s": round(time.monotonic() - t0, 1),
    }
    exported.metadata["training"] = report
    return exported, report


def _say(row: dict[str, Any]) -> None:
    js = f"imitation JS {row.get('imitation_js', float('nan')):.4f} / "
    js += f"{row.get('imitation_limit', float('nan')):.4f}"
    if row.get("judged") is False:
        judged = "criterion not judged (outside the imitation limit)"
    else:
        judged = f"margin {row['margin']:+.4f}, confirmed {row['confirmed']}"
    print(
        f"[integrator] round {row['round']}: mse {row['mse']:.5f}, {js}, {judged} "
        f"({row['wall_s']:.0f} s)",
        flush=True,
    )


#: the recurrent distillers a profile's ``recurrent_memory`` names
MEMORIES = ("integrator", "gru")


def trainer(kind: str, cfg: dict[str, Any]) -> Callable[..., tuple[Policy, dict]]:
    """The distiller of ``kind`` (``recurrent`` or ``memoryless``) under profile ``cfg``;
    :class:`ConfigError` for a ``recurrent_memory`` it does not name."""
    if cfg["recurrent_memory"] not in MEMORIES:
        raise ConfigError(
            f"recurrent_memory: {cfg['recurrent_memory']!r} is not one of {', '.join(MEMORIES)}"
        )
    if kind != "recurrent":
        return distill.train_memoryless
    return train_integrator if cfg["recurrent_memory"] == "integrator" else distill.train_recurrent
