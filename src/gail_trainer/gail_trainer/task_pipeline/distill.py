"""Lambda-free policies of a task from the expert's demos: a recurrent GRU (sequence BC) and
a memoryless MLP (BC). No ROS.

**Demos.** The expert's runs under Algorithm 2 (:func:`demos`), executing its sampled actions
(``demo_sampled``, as the thesis's demos do; a deterministic expert shows only its own narrow
paths), with its features and its mean action at every state: the students fit the mean.
The expert acts on lambda_t, and lambda_t is a function of the run's history of
constraint rewards, which are functions of the states visited; the task's features carry the
constraint-relevant parts of the state (for ``diff_drive``: inside the dock, inside each hazard,
the distance to each edge), so a policy with memory over the features alone can act as the
expert does, and keep its per-run guarantee. A memoryless pi(s) can match it only in
expectation.

**Recurrent**, ``recurrent_memory: gru`` (``gaussian_gru`` in the policy file; the default
memory is :mod:`integrator`'s units, which can hold lambda exactly where a GRU drifts): a GRU of
``recurrent_hidden`` units over the features, a linear head squashed by tanh onto the action
box, fitted by mean squared error to the expert's actions (scaled to [-1, 1]). Every run is one
sequence from its step 0 with a zero hidden state, as at execution; backpropagation is truncated
to ``recurrent_chunk`` steps with the hidden state carried across windows, so the memory spans
the whole run. Every ``recurrent_eval_every`` epochs the policy is evaluated under the expert's
own per-run criterion and, on a task with an objective, against the expert's objective less
``objective_tolerance`` of it (a student that meets the requirements by giving up the objective,
e.g. a HalfCheetah that stands still, is not where to stop); both are confirmed on fresh seeds.
Training stops at the first confirmed evaluation (the one exported), else the last is exported.

**Memoryless**: an MLP on the features with the same head and loss, judged in expectation
after every block of ``memoryless_epochs / (memoryless_rounds + 1)`` epochs and stopped, as the
recurrent one, at the first evaluation that meets the criterion with the objective at its
floor, confirmed on fresh seeds.

**DAgger** (given the expert, ``dagger_runs`` > 0). Cloning the demos alone fails in closed loop:
on ``diff_drive`` the GRU's squared error fell to 0.006 while its runs left the demos' states
for good (imitation JS 0.86 to 0.99, no time in the dock), since deterministic demos show only
the expert's own narrow paths. So the student drives: after every evaluation that is not
confirmed, ``dagger_runs`` runs of the current student are labelled, state by state, with the
expert's action pi(s_t, lambda_t), lambda_t from Algorithm 2 along the student's own run, and
added to the data (as whole runs from step 0, for the GRU). The imitation JS still compares with
the expert's own runs.

**Imitation** (tasks with a top view), reported, not a stop condition: the JS divergence
between the occupancy of (x, y) of the policy's runs and the expert's, under the protocol both
are evaluated by (deterministic actions) and with the same sample size: the policy over half of
the expert's reference runs (:func:`reference`, fresh seeds) against their second half, limit
twice the JS between the two halves. Between deterministic policies this is far stricter than
the task: every expert run settles on one thin patrol cycle (split-half JS 0.0024 on
``diff_drive``), and a student that meets the per-run criterion on a cycle a few cells away
scores a JS near 0.8.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import torch

from acrl_policy.policy_file import LOG_STD_MIN, Policy
from acrl_policy.task_policy import make_task_policy
from acrl_sim.tasks.api import Task
from gail_trainer.distill.recurrent import gru_weights
from gail_trainer.report.evaluation import js_divergence
from gail_trainer.task_pipeline.evaluate import TaskRollout, evaluate, log_row, rollout
from gail_trainer.task_pipeline.learners import CONFIRM_SEED, EVAL_SEED
from gail_trainer.threads import set_threads

#: the seed of the demos' runs (the evaluations use others)
DEMO_SEED = 50_000
#: the seed of the DAgger rounds' student runs (plus the epoch)
DAGGER_SEED = 60_000
#: occupancy histogram cells a side
OCC_BINS = 50


def demos(expert: Policy, task: Task, runs: int, steps: int, sampled: bool) -> TaskRollout:
    """The expert's runs under Algorithm 2, with its features, its actions and its mean action
    at every state (``labels``); ``sampled``: the runs execute its sampled actions."""
    return rollout(
        expert, task, runs, steps, DEMO_SEED, not sampled, keep_demo=True, labeller=expert
    )


def reference(expert: Policy, task: Task, runs: int, steps: int) -> np.ndarray:
    """The states of the expert's deterministic runs: what imitation is judged against."""
    return rollout(expert, task, runs, steps, DEMO_SEED + 1, True).states


def demo_arrays(demo: TaskRollout, ref: np.ndarray) -> dict[str, np.ndarray]:
    """The demos and the reference runs' states as named arrays (``demos.npz``)."""
    return {
        "features": demo.features,
        "actions": demo.actions,
        "labels": demo.labels,
        "states": demo.states,
        "rewards": demo.rewards,
        "lambdas": demo.lambdas,
        "objective": demo.objective,
        "reference": ref,
    }


def load_demos(path) -> tuple[TaskRollout, np.ndarray]:
    """Demos and reference saved by :func:`demo_arrays` (plain arrays, no unpickling)."""
    with np.load(path, allow_pickle=False) as z:
        demo = TaskRollout(
            z["rewards"],
            z["objective"],
            z["lambdas"],
            z["states"],
            z["actions"],
            z["features"],
            z["labels"],
        )
        return demo, z["reference"]


def targets(task: Task, demo: TaskRollout) -> np.ndarray:
    """What the students fit: the expert's mean action at every demo state, on [-1, 1]."""
    a = demo.labels if demo.labels is not None else demo.actions
    return scaled_actions(task, a).astype(np.float32)


def scaled_actions(task: Task, actions: np.ndarray) -> np.ndarray:
    """Actions onto [-1, 1] (the network's tanh range), kept off the ends."""
    low, high = task.action_low, task.action_high
    return np.clip(2.0 * (actions - low) / (high - low) - 1.0, -0.999, 0.999)


def occupancy(task: Task, states: np.ndarray) -> np.ndarray | None:
    """The normalised (x, y) histogram of states ``(..., d)`` over the top view (None: none)."""
    view = task.top_view()
    if view is None:
        return None
    xy = np.asarray(states, dtype=np.float64).reshape(-1, task.state_dim)[:, [view.x, view.y]]
    x0, x1, y0, y1 = view.extent
    u = np.clip(((xy - [x0, y0]) / [x1 - x0, y1 - y0] * OCC_BINS).astype(int), 0, OCC_BINS - 1)
    h = np.bincount(u[:, 0] * OCC_BINS + u[:, 1], minlength=OCC_BINS**2).astype(np.float64)
    return h / h.sum()


def imitation(
    policy: Policy, task: Task, ref: np.ndarray | None, deterministic: bool, seed: int
) -> dict[str, Any] | None:
    """Imitation JS against the expert's runs ``ref`` (states ``(T+1, R, d)``) under their
    protocol, against twice their split-half JS."""
    if ref is None or task.top_view() is None:
        return None
    steps, runs = ref.shape[0] - 1, ref.shape[1]
    half = runs // 2
    ro = rollout(policy, task, half, steps, seed, deterministic)
    a, b = ref[:-1, :half], ref[:-1, half:]
    limit = 2.0 * js_divergence(occupancy(task, a), occupancy(task, b))
    js = js_divergence(occupancy(task, ro.states[:-1]), occupancy(task, b))
    return {"js": round(js, 5), "limit": round(limit, 5), "met": bool(js <= limit)}


class GRUPolicyNet(torch.nn.Module):
    """A GRU over the features; the mean action from ``tanh(head [h_t, x_t])`` (``head`` > 0:
    the input reaches the action directly, the memory adds what the history tells) or from
    ``h_t`` alone."""

    def __init__(self, k: int, hidden: int, a: int, head: int = 0) -> None:
        super().__init__()
        self.gru = torch.nn.GRU(k, hidden, batch_first=False)
        self.head = torch.nn.Linear(hidden + k, head) if head else None
        self.mu = torch.nn.Linear(head or hidden, a)

    def forward(self, x: torch.Tensor, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out, h = self.gru(x, h)
        if self.head is not None:
            out = torch.tanh(self.head(torch.cat([out, x], dim=-1)))
        return torch.tanh(self.mu(out)), h


def _export_gru(net: GRUPolicyNet, task: Task, extra: dict[str, Any]) -> Policy:
    g = net.gru
    weights = gru_weights(g, ("mu", net.mu), net.head)
    arch = {
        "type": "gaussian_gru",
        "activation": "tanh",
        "hidden_size": g.hidden_size,
        "obs_dim": g.input_size,
        "head_hidden": net.head.out_features if net.head is not None else 0,
    }
    return make_task_policy("recurrent", task, arch, weights, extra)


def _mlp(k: int, hidden: list[int], a: int) -> torch.nn.Sequential:
    layers: list[torch.nn.Module] = []
    for h in hidden:
        layers += [torch.nn.Linear(k, h), torch.nn.ReLU()]
        k = h
    return torch.nn.Sequential(*layers, torch.nn.Linear(k, a))


def mlp_weights(net: torch.nn.Sequential) -> tuple[dict[str, np.ndarray], list[int]]:
    """An :func:`_mlp`'s weights under the policy file's names (``hidden.K.*``, ``mu.*``) and
    its hidden widths."""
    lins = [m for m in net if isinstance(m, torch.nn.Linear)]
    weights: dict[str, np.ndarray] = {}
    for i, lin in enumerate(lins):
        name = f"hidden.{i}" if i < len(lins) - 1 else "mu"
        weights[f"{name}.weight"] = lin.weight.detach().numpy().astype(np.float64)
        weights[f"{name}.bias"] = lin.bias.detach().numpy().astype(np.float64)
    return weights, [lin.out_features for lin in lins[:-1]]


def _export_mlp(net: torch.nn.Sequential, task: Task, extra: dict[str, Any]) -> Policy:
    weights, hidden = mlp_weights(net)
    # a squashed Gaussian at the smallest std: its mean is the fitted action
    weights["log_std.weight"] = np.zeros_like(weights["mu.weight"])
    weights["log_std.bias"] = np.full_like(weights["mu.bias"], LOG_STD_MIN)
    arch = {
        "type": "squashed_gaussian_mlp",
        "activation": "relu",
        "hidden": hidden,
        "obs_dim": net[0].in_features,
    }
    return make_task_policy("distilled", task, arch, weights, extra)


def objective_floor(expert: Policy | None, task: Task, cfg: dict[str, Any]) -> float | None:
    """The least objective a student may stop at: the expert's own (same evaluation protocol
    and seeds) less ``objective_tolerance`` of its size; None for a task without an objective
    (or without the expert)."""
    if expert is None or not task.has_objective:
        return None
    summary, _ = evaluate(
        expert, task, "expert", cfg["eval_runs"], seed=EVAL_SEED, deterministic=cfg["deterministic"]
    )
    o = summary["objective"]["mean"]
    return o - cfg["objective_tolerance"] * abs(o)


def _good(summary: dict[str, Any], floor: float | None) -> bool:
    return bool(summary["meets_criterion"]) and (
        floor is None or summary["objective"]["mean"] >= floor
    )


def _judge(
    policy: Policy,
    task: Task,
    cfg: dict[str, Any],
    kind: str,
    ref: np.ndarray | None,
    n: int,
    floor: float | None = None,
    imitation_first: bool = False,
) -> dict[str, Any]:
    """One evaluation row: the criterion and the objective against ``floor``, their
    confirmation on fresh seeds, the imitation JS. With ``imitation_first``, a policy outside
    its imitation limit is not evaluated further (``judged`` False); the seeds do not depend on
    it, so a row it does judge is the one it would have been."""
    imit = imitation(policy, task, ref, cfg["deterministic"], EVAL_SEED + 500 + n)
    js = {} if imit is None else {"imitation_js": imit["js"], "imitation_limit": imit["limit"]}
    if imitation_first and imit is not None and not imit["met"]:
        return {"judged": False, "confirmed": False, **js}
    row = criterion_row(policy, task, cfg, kind, n, floor)
    row.update(js)
    return row


def criterion_row(
    policy: Policy, task: Task, cfg: dict[str, Any], kind: str, n: int, floor: float | None
) -> dict[str, Any]:
    """The criterion and the objective against ``floor`` (seeds ``EVAL_SEED + n``), and their
    confirmation on fresh seeds when they hold (``CONFIRM_SEED + n``)."""
    det = cfg["deterministic"]
    summary, _ = evaluate(
        policy, task, kind, cfg["eval_runs"], seed=EVAL_SEED + n, deterministic=det
    )
    row: dict[str, Any] = {"margin": summary["margin"], **log_row(summary), "confirmed": False}
    if floor is not None:
        row["objective_floor"] = round(floor, 5)
    # the stop is the criterion with the objective at its floor, confirmed; imitation is
    # reported beside it (between two deterministic policies, each tracing a thin limit cycle,
    # occupancy JS is far stricter than the task: see the module)
    if _good(summary, floor):
        confirm, _ = evaluate(
            policy, task, kind, cfg["eval_runs"], seed=CONFIRM_SEED + n, deterministic=det
        )
        row["confirmed"] = _good(confirm, floor)
    return row


def dagger_round(
    student: Policy, expert: Policy, task: Task, runs: int, steps: int, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    """The student's own runs, every state labelled with the expert's action (features
    ``(T, runs, k)``, labels scaled to [-1, 1])."""
    ro = rollout(
        student, task, runs, steps, seed, True, keep_states=False, keep_demo=True, labeller=expert
    )
    return ro.features, scaled_actions(task, ro.labels).astype(np.float32)


def train_recurrent(
    task: Task,
    demo: TaskRollout,
    cfg: dict[str, Any],
    expert: Policy | None = None,
    ref: np.ndarray | None = None,
) -> tuple[Policy, dict]:
    """Sequence BC of the GRU on the demos, and with ``expert`` DAgger rounds; stops at a
    confirmed criterion (see the module)."""
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    rng = np.random.default_rng(cfg["seed"])
    x = torch.from_numpy(demo.features.astype(np.float32))  # (T, R, k)
    y = torch.from_numpy(targets(task, demo))
    steps, runs, k = x.shape  # an epoch: as many runs as the demos, drawn from all the data
    net = GRUPolicyNet(k, cfg["recurrent_hidden"], task.action_dim, cfg["recurrent_head"])
    opt = torch.optim.Adam(net.parameters(), lr=cfg["recurrent_lr"])
    floor = objective_floor(expert, task, cfg)
    history: list[dict[str, Any]] = []
    t0 = time.monotonic()
    chosen: Policy | None = None
    for epoch in range(1, cfg["recurrent_epochs"] + 1):
        order = rng.permutation(x.shape[1])[:runs]
        total = 0.0
        for start in range(0, runs, cfg["recurrent_batch"]):
            idx = torch.from_numpy(order[start : start + cfg["recurrent_batch"]])
            h = torch.zeros(1, len(idx), cfg["recurrent_hidden"])
            for t in range(0, steps, cfg["recurrent_chunk"]):
                xb, yb = (
                    x[t : t + cfg["recurrent_chunk"], idx],
                    y[t : t + cfg["recurrent_chunk"], idx],
                )
                pred, h = net(xb, h)
                loss = ((pred - yb) ** 2).mean()
                opt.zero_grad()
                loss.backward()
                opt.step()
                h = h.detach()
                total += loss.item() * xb.shape[0] * xb.shape[1]
        row: dict[str, Any] = {
            "epoch": epoch,
            "mse": round(total / (steps * runs), 6),
            "wall_s": round(time.monotonic() - t0, 1),
        }
        if epoch % cfg["recurrent_eval_every"] == 0 or epoch == cfg["recurrent_epochs"]:
            pol = _export_gru(net, task, {})
            row.update(_judge(pol, task, cfg, "recurrent", ref, epoch, floor))
            if row["confirmed"]:
                chosen = pol
            elif expert is not None and cfg["dagger_runs"]:
                fx, fy = dagger_round(
                    pol, expert, task, cfg["dagger_runs"], steps, DAGGER_SEED + epoch
                )
                x = torch.cat([x, torch.from_numpy(fx)], dim=1)
                y = torch.cat([y, torch.from_numpy(fy)], dim=1)
                row["dagger_runs_total"] = int(x.shape[1] - runs)
            print(
                f"[recurrent] epoch {epoch}: mse {row['mse']:.5f}, margin {row['margin']:+.4f}, "
                f"imitation JS {row.get('imitation_js', float('nan')):.4f} / "
                f"{row.get('imitation_limit', float('nan')):.4f}, confirmed {row['confirmed']} "
                f"({row['wall_s']:.0f} s)",
                flush=True,
            )
        history.append(row)
        if chosen is not None:
            break
    report = {
        "learner": "recurrent sequence BC (GRU)" + (" with DAgger" if expert is not None else ""),
        "epochs": history,
        "stopped_at_criterion": chosen is not None,
        "wall_s": round(time.monotonic() - t0, 1),
    }
    policy = _export_gru(net, task, {"training": report})
    return policy, report


def train_memoryless(
    task: Task,
    demo: TaskRollout,
    cfg: dict[str, Any],
    expert: Policy | None = None,
    ref: np.ndarray | None = None,
) -> tuple[Policy, dict]:
    """BC of an MLP pi(s) on the demos' (features, action) pairs, judged after every
    ``memoryless_epochs / (memoryless_rounds + 1)`` epochs; stops at the first confirmed
    criterion (in expectation), else, with ``expert``, a DAgger round follows."""
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    rng = np.random.default_rng(cfg["seed"])
    x = torch.from_numpy(demo.features.reshape(-1, demo.features.shape[-1]).astype(np.float32))
    y = torch.from_numpy(targets(task, demo).reshape(-1, task.action_dim))
    net = _mlp(x.shape[1], list(cfg["net_arch"]), task.action_dim)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    history: list[dict[str, Any]] = []
    t0 = time.monotonic()
    n, steps = len(x), demo.features.shape[0]  # an epoch: as many pairs as the demos have
    rounds = cfg["memoryless_rounds"] if expert is not None and cfg["dagger_runs"] else 0
    every = max(1, cfg["memoryless_epochs"] // (rounds + 1))
    floor = objective_floor(expert, task, cfg)
    chosen = False
    for epoch in range(1, cfg["memoryless_epochs"] + 1):
        order = torch.from_numpy(rng.permutation(len(x))[:n])
        total = 0.0
        for start in range(0, n, 4096):
            idx = order[start : start + 4096]
            loss = ((torch.tanh(net(x[idx])) - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += loss.item() * len(idx)
        row: dict[str, Any] = {
            "epoch": epoch,
            "mse": round(total / n, 6),
            "wall_s": round(time.monotonic() - t0, 1),
        }
        history.append(row)
        if epoch % every and epoch != cfg["memoryless_epochs"]:
            continue
        # judged after every block of epochs: stop at the first confirmed criterion (in
        # expectation, with the objective at its floor), else a DAgger round
        pol = _export_mlp(net, task, {})
        row.update(_judge(pol, task, cfg, "distilled", ref, 900 + epoch, floor))
        print(
            f"[memoryless] epoch {epoch}: mse {row['mse']:.5f}, margin {row['margin']:+.4f}, "
            f"confirmed {row['confirmed']} ({row['wall_s']:.0f} s)",
            flush=True,
        )
        if row["confirmed"]:
            chosen = True
            break
        if rounds and epoch // every <= rounds:
            fx, fy = dagger_round(
                pol, expert, task, cfg["dagger_runs"], steps, DAGGER_SEED + 1000 + epoch
            )
            x = torch.cat([x, torch.from_numpy(fx.reshape(-1, fx.shape[-1]))])
            y = torch.cat([y, torch.from_numpy(fy.reshape(-1, fy.shape[-1]))])
            row["dagger_pairs_total"] = int(len(x) - n)
    report = {
        "learner": "memoryless BC (MLP)" + (" with DAgger" if rounds else ""),
        "epochs": history,
        "stopped_at_criterion": chosen,
        "wall_s": round(time.monotonic() - t0, 1),
    }
    return _export_mlp(net, task, {"training": report}), report
