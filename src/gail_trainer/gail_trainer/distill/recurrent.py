"""Sequence behavioural cloning of a recurrent pi(a_t | s_0 .. s_t): the expert's per-run
guarantee without lambda. No ROS.

**Why memory.** Under Algorithm 2, lambda_t is a deterministic function of the pose history
(lambda <- [lambda - eta (r(s) - c)]_+ applied over s_0 .. s_t). The expert pi(s, lambda) is
therefore a policy of the pose history, and a policy with memory over the pose alone can act as
it does: leave a region when the history says so, which a memoryless pi(s) cannot (its stays have
a long tail, and its worst run falls near 0: ``bench/occupancy_bound.py``). At execution it needs
no lambda, no dual updater and neither eta nor c_i.

Reads top to bottom: demos as whole runs -> the network (a GRU over the scaled position, a
categorical head over K direction bins, as the memoryless learner's) -> training on whole runs
-> evaluation under the expert's own criterion -> export to the policy file (kind
``recurrent``, numpy inference in ``acrl_policy.policy_file``).

**Whole runs, not truncated windows.** Every demo run is one sequence from its step 0, where the
hidden state is zero exactly as at execution (``policy_node`` resets it on a pose stamped step
0), so there is no burn-in to choose and no state to guess. Backpropagation runs through the
whole run (1,000 steps for the demos): the clock the policy must learn integrates over the run
(lambda_T is eta times the run's whole deficit), and a truncation shorter than a stay in a region
(about 150-190 steps) would cut exactly the dependence that matters. Runs of different lengths
(a recorded graph run beside 1,000-step demos) are padded and masked. The recurrence runs
through :class:`GRUScan`, torch's GRU written out in numpy forward and backward: the same
gradients, at 0.46x of ``torch.nn.GRU``'s time a batch here (``bench/distill_recurrent.py``).

**Inputs and averaging.** Besides the scaled position, the GRU sees for each disc 1[inside]
and the scaled distance to its edge (``region_inputs``): functions of the pose, stored with the
policy, that make the clock lambda_{t+1} = [lambda_t - eta (r(s_t) - c)]_+ one the GRU can
integrate, instead of a sharp edge it must first find. The weights evaluated and exported are
an exponential moving average of the trained ones (``ema_decay``): the occupancy, and so the
imitation JS, moved with SGD noise from one epoch to the next (the red/blue balance).

**Selection.** A tenth of the runs is held out; after each epoch the held-out NLL is logged,
and every ``eval_every_epochs`` the policy is evaluated (``eval_runs`` x ``eval_steps``,
Algorithm 2 tracked for the report only) with the imitation JS under the demos' protocol. The
exported weights are the evaluated epoch with the best :func:`demos.selection_margin`.

With ``stop_on_criterion`` training ends at the first evaluation that meets the criterion and
whose evaluation on fresh seeds (``CONFIRM_SEED``) meets it too, the one exported (``epochs`` is
then a budget).

``bench/distill_recurrent.py`` measures what it achieves (``docs/experiments``): the held-out
likelihood against the expert's own, the per-run figures over runs five times the demos'
length, the imitation JS, and how well a linear readout of the hidden state gives lambda.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from acrl_policy.policy_file import Policy, make_metadata
from acrl_sim.bag import Transitions
from acrl_sim.world import TaskConfig
from gail_trainer.distill.demos import Demos, direction_bins, evaluation_row
from gail_trainer.expert.train_expert import EvalLog, tensorboard_logger
from gail_trainer.report.evaluation import distilled_criterion
from gail_trainer.threads import set_threads

#: the seed offset of a stop's confirming evaluation (the periodic ones use 10,000 + epoch)
CONFIRM_SEED = 20_000

# -- demos as whole runs ----------------------------------------------------------------------


def run_sequences(
    demos: Demos, k: int, inputs: Policy
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Pad the demo runs into ``obs (R, T, d)`` (the network input of ``inputs``, a policy of
    the same architecture), ``bins (R, T)`` and ``mask (R, T)``, each run from its first step,
    in step order (the bag reader gives rows run by run, step by step)."""
    ids, starts, lengths = np.unique(demos.run, return_index=True, return_counts=True)
    order = np.argsort(starts)
    ids, starts, lengths = ids[order], starts[order], lengths[order]
    t_max = int(lengths.max())
    x = inputs.observe(demos.states)
    obs = np.zeros((len(ids), t_max, x.shape[1]), dtype=np.float32)
    bins = np.zeros((len(ids), t_max), dtype=np.int64)
    mask = np.zeros((len(ids), t_max), dtype=bool)
    all_bins = direction_bins(demos.actions, k)
    for i, (s, n) in enumerate(zip(starts, lengths, strict=True)):
        if not np.array_equal(demos.step[s : s + n], np.arange(n) + demos.burn_in):
            raise ValueError(f"demo run {ids[i]}: its steps are not one stretch in step order")
        obs[i, :n] = x[s : s + n]
        bins[i, :n] = all_bins[s : s + n]
        mask[i, :n] = True
    return torch.from_numpy(obs), torch.from_numpy(bins), torch.from_numpy(mask)


# -- the network --------------------------------------------------------------------------------


def _sigmoid(x: np.ndarray) -> np.ndarray:
    """In place: ``x <- 1 / (1 + exp(-x))``."""
    np.negative(x, out=x)
    np.exp(x, out=x)
    x += 1.0
    return np.reciprocal(x, out=x)


class GRUScan(torch.autograd.Function):
    """torch's GRU recurrence (gate order r, z, n; ``n = tanh(W_in x + b_in + r (W_hn h +
    b_hn))``, ``h' = (1 - z) n + z h``) over a whole sequence, forward and backward written out
    in numpy: the same function and the same gradients as ``torch.nn.GRU`` (to float32
    rounding), at a fraction of its cost here. At these sizes (32 runs x 64 units a step, 1,000
    steps) a step costs the per-operation overhead, not arithmetic, so a step is as few numpy
    operations on contiguous blocks as the equations allow:

    * **Batch last**: inputs ``x (T, d, B)``, states ``(H, B)``, so that every gate is a
      contiguous block of rows (batch first, they were strided column slices; a training
      batch with the earlier batch-first scan took 1.3x as long, timed in alternation).
    * **One matrix product a step**, the input projection and the biases included: ``[h; x; 1]``
      is kept per step in one buffer, and ``W (4H, H + d + 1)`` gives the r and z
      pre-activations, ``W_hn h + b_hn`` and ``W_in x + b_in`` at once. The backward is one
      product a step as well, and every weight and bias gradient is a block of one product of
      all steps after its loop.
    * The local derivatives that depend on the forward values alone (``(1 - z)(1 - n^2)``,
      ``r (1 - r)(W_hn h + b_hn)``, ``(h - n) z (1 - z)``) are formed for all steps at once,
      before the backward's loop, in the forward's buffers. So it runs once per forward: a
      second backward through the same graph raises instead of reading overwritten buffers.

    ``x (T, d, B)``, ``h0 (H, B)`` and torch's four GRU parameters; returns ``hs (T, H, B)``."""

    @staticmethod
    def forward(ctx, x, h0, w_ih, w_hh, b_ih, b_hh):
        xs = x.detach().numpy()
        steps, d, batch = xs.shape
        h = h0.shape[0]
        w_i, w_h = w_ih.detach().numpy(), w_hh.detach().numpy()
        b_i, b_h = b_ih.detach().numpy(), b_hh.detach().numpy()
        # rows: r and z pre-activations | W_hn h + b_hn | W_in x + b_in; columns: h | x | 1
        w = np.zeros((4 * h, h + d + 1), np.float32)
        w[: 2 * h, :h], w[: 2 * h, h:-1] = w_h[: 2 * h], w_i[: 2 * h]
        w[: 2 * h, -1] = b_i[: 2 * h] + b_h[: 2 * h]
        w[2 * h : 3 * h, :h], w[2 * h : 3 * h, -1] = w_h[2 * h :], b_h[2 * h :]
        w[3 * h :, h:-1], w[3 * h :, -1] = w_i[2 * h :], b_i[2 * h :]
        hx = np.empty((steps + 1, h + d + 1, batch), np.float32)  # [h_t; x_t; 1] per step
        hx[0, :h] = h0.detach().numpy()
        hx[:-1, h:-1] = xs
        hx[-1, h:-1] = 0.0  # no input after the last step: never read, but never garbage
        hx[:, -1] = 1.0
        pre = np.empty((steps, 4 * h, batch), np.float32)  # then r, z (sigmoid) | ghn | n
        tmp = np.empty((h, batch), np.float32)
        for t in range(steps):
            p = pre[t]
            np.matmul(w, hx[t], out=p)
            rz, ghn, n = p[: 2 * h], p[2 * h : 3 * h], p[3 * h :]
            _sigmoid(rz)
            np.multiply(rz[:h], ghn, out=tmp)
            n += tmp
            np.tanh(n, out=n)
            h_new = hx[t + 1, :h]
            np.subtract(hx[t, :h], n, out=tmp)
            tmp *= rz[h:]
            np.add(n, tmp, out=h_new)
        ctx.w = w
        ctx.saved = (pre, hx)
        ctx.dims = (h, d)
        return torch.from_numpy(hx[1:, :h])

    @staticmethod
    def backward(ctx, grad_hs):
        if ctx.saved is None:
            raise RuntimeError("GRUScan: one backward per forward (its buffers are reused)")
        pre, hx = ctx.saved
        ctx.saved = None
        h, d = ctx.dims
        gout = grad_hs.contiguous().numpy()
        steps, _, batch = pre.shape
        r, z = pre[:, :h], pre[:, h : 2 * h]
        ghn, n = pre[:, 2 * h : 3 * h], pre[:, 3 * h :]
        # the forward buffers become the local derivatives, in place, for every step at once
        c_z = hx[:-1, :h] - n  # d h' / d z = h - n, times z (1 - z) below
        c_z *= z
        c_z *= 1.0 - z
        np.multiply(n, n, out=n)
        np.subtract(1.0, n, out=n)
        n *= 1.0 - z  # c_n: d h' / d(n's pre-activation) = (1 - z)(1 - n^2)
        c_n = n
        ghn *= r
        ghn *= 1.0 - r  # c_r: d(n's pre-activation) / d(r's) = r (1 - r) (W_hn h + b_hn)
        c_r = ghn
        # dL/d(each row block of W [h; x; 1]) per step, in the order of pre's rows
        dpre = np.empty_like(pre)
        w_h = np.ascontiguousarray(ctx.w[:, :h].T)  # (H, 4H): d/dh of every row block
        dh = np.zeros((h, batch), np.float32)
        back = np.empty((h, batch), np.float32)
        for t in range(steps - 1, -1, -1):
            dh += gout[t]
            dp = dpre[t]
            dan = dp[3 * h :]
            np.multiply(dh, c_n[t], out=dan)  # dL/d(n's pre-activation)
            np.multiply(dan, r[t], out=dp[2 * h : 3 * h])  # dL/d(W_hn h + b_hn)
            np.multiply(dan, c_r[t], out=dp[:h])  # dL/d(r's pre-activation)
            np.multiply(dh, c_z[t], out=dp[h : 2 * h])  # dL/d(z's pre-activation)
            dh *= z[t]
            np.matmul(w_h, dp, out=back)
            dh += back
        dw = np.tensordot(dpre, hx[:-1], axes=([0, 2], [0, 2]))  # (4H, H + d + 1)
        d_wih = np.concatenate([dw[: 2 * h, h:-1], dw[3 * h :, h:-1]])
        d_whh = dw[: 3 * h, :h]
        d_bih = np.concatenate([dw[: 2 * h, -1], dw[3 * h :, -1]])
        d_bhh = dw[: 3 * h, -1]
        dx = None
        if ctx.needs_input_grad[0]:
            dx = torch.from_numpy(np.matmul(np.ascontiguousarray(ctx.w[:, h:-1].T), dpre))
        return (
            dx,
            torch.from_numpy(dh),
            *(torch.from_numpy(np.ascontiguousarray(a)) for a in (d_wih, d_whh, d_bih, d_bhh)),
        )


def gru_sequence(gru: torch.nn.GRU, x: torch.Tensor, h0: torch.Tensor | None = None):
    """The hidden states ``(T, H, B)`` of a one-layer float32 GRU over the time-major,
    batch-last inputs ``x (T, d, B)``, through :class:`GRUScan`; ``h0 (1, B, H)`` as torch's."""
    h = x.new_zeros(gru.hidden_size, x.shape[2]) if h0 is None else h0[0].T.contiguous()
    params = (gru.weight_ih_l0, gru.weight_hh_l0, gru.bias_ih_l0, gru.bias_hh_l0)
    return GRUScan.apply(x, h, *params)


def _batch_last_linear(layer: torch.nn.Linear, v: torch.Tensor) -> torch.Tensor:
    """``layer`` applied to ``v (T, in, B)`` -> ``(T, out, B)``."""
    weight = layer.weight.expand(v.shape[0], -1, -1)
    return torch.baddbmm(layer.bias[None, :, None], weight, v)


class RecurrentDirectionNet(torch.nn.Module):
    """GRU over the scaled position (and the region-edge features), then logits over K direction
    bins from the hidden state; with ``head_hidden`` > 0, from a tanh layer over the hidden
    state and the current input instead (more room for the action's nonlinear dependence on
    the position than a linear readout of the memory)."""

    def __init__(
        self, hidden_size: int, directions: int, inputs: int = 2, head_hidden: int = 0
    ) -> None:
        super().__init__()
        self.gru = torch.nn.GRU(inputs, hidden_size, batch_first=True)
        self.head = torch.nn.Linear(hidden_size + inputs, head_hidden) if head_hidden else None
        self.logits = torch.nn.Linear(head_hidden or hidden_size, directions)
        self.scan = True  # backpropagate through GRUScan (False: torch's GRU, as the bench times)

    def forward(self, obs: torch.Tensor, h0: torch.Tensor | None = None):
        """``obs (B, T, d)`` -> ``logits (B, T, K)``, hidden states ``(B, T, H)`` (views of
        the scan's batch-last tensors when training)."""
        # the scan for backpropagation, batch-last throughout (its layout); without gradients
        # torch's own GRU, which keeps no per-step gates (a held-out pass over 1,000 runs of
        # 1,000 steps would keep 1.3 GB)
        if not (self.scan and torch.is_grad_enabled()):
            hs = self.gru(obs, h0)[0]
            feat = hs if self.head is None else torch.tanh(self.head(torch.cat([hs, obs], -1)))
            return self.logits(feat), hs
        x = obs.permute(1, 2, 0).contiguous()  # (T, d, B)
        hs = gru_sequence(self.gru, x, h0)
        feat = hs
        if self.head is not None:
            feat = torch.tanh(_batch_last_linear(self.head, torch.cat([hs, x], dim=1)))
        logits = _batch_last_linear(self.logits, feat)
        return logits.permute(2, 0, 1).contiguous(), hs.permute(2, 0, 1)


def make_net(cfg: dict[str, Any], task: TaskConfig) -> RecurrentDirectionNet:
    """The profile's network for ``task``: the position, and with ``region_inputs`` each
    region's 1[inside] and edge distance."""
    inputs = 2 + 2 * task.num_regions if cfg["region_inputs"] else 2
    return RecurrentDirectionNet(cfg["hidden_size"], cfg["directions"], inputs, cfg["head_hidden"])


def masked_nll(net: RecurrentDirectionNet, obs, bins, mask) -> torch.Tensor:
    logits, _ = net(obs)
    logp = torch.log_softmax(logits, dim=-1).gather(-1, bins.unsqueeze(-1)).squeeze(-1)
    return -(logp * mask).sum() / mask.sum()


def gru_weights(
    gru: torch.nn.GRU, out: tuple[str, torch.nn.Linear], head: torch.nn.Linear | None
) -> dict[str, np.ndarray]:
    """A one-layer GRU, its optional ``head`` layer and its output layer ``(name, layer)`` as
    the policy file's float64 arrays (``gru.*``, ``head.*``, ``NAME.*``)."""
    w = {
        "gru.weight_ih": gru.weight_ih_l0,
        "gru.weight_hh": gru.weight_hh_l0,
        "gru.bias_ih": gru.bias_ih_l0,
        "gru.bias_hh": gru.bias_hh_l0,
        f"{out[0]}.weight": out[1].weight,
        f"{out[0]}.bias": out[1].bias,
    }
    if head is not None:
        w["head.weight"], w["head.bias"] = head.weight, head.bias
    return {k: v.detach().cpu().numpy().astype(np.float64) for k, v in w.items()}


def net_to_policy(
    net: RecurrentDirectionNet,
    task: TaskConfig,
    extra: dict[str, Any] | None = None,
    region_inputs: bool = False,
) -> Policy:
    """The network as a ``recurrent`` :class:`Policy` (``categorical_direction_gru``), with the
    task's discs as ``region_inputs`` when the network takes them."""
    g = net.gru
    weights = gru_weights(g, ("logits", net.logits), net.head)
    arch = {
        "type": "categorical_direction_gru",
        "activation": "tanh",
        "hidden_size": g.hidden_size,
        "directions": net.logits.out_features,
        "head_hidden": net.head.out_features if net.head is not None else 0,
        "obs_dim": g.input_size,
        "action_dim": 2,
        "region_inputs": {
            "centers": task.centers.tolist(),
            "radii": task.radii.tolist(),
        }
        if region_inputs
        else None,
    }
    meta = make_metadata(
        "recurrent",
        task.region_names,
        arch,
        task.size,
        task.augmentation.lambda_scale,
        {"task": task.to_dict(), **(extra or {})},
    )
    return Policy(meta, weights)


# -- training -----------------------------------------------------------------------------------


def train_recurrent(
    cfg: dict[str, Any],
    task: TaskConfig,
    tr: Transitions,
    log_path: Path | None = None,
    progress: bool = True,
    tensorboard: str | Path | None = None,
) -> tuple[Policy, dict[str, Any]]:
    """Sequence BC of a recurrent policy on the demo runs ``tr``; returns the policy (the best
    evaluated epoch) and a training report. ``tensorboard``: a folder for SB3's TensorBoard
    logger (each epoch's row as ``eval/<column>`` at its epoch, ``train/nll`` per update)."""
    set_threads(cfg["torch_threads"])
    torch.manual_seed(cfg["seed"])
    t_start = time.monotonic()
    k = cfg["directions"]
    demos = Demos(tr, task)
    regions = cfg["region_inputs"]
    net = make_net(cfg, task)
    obs, bins, mask = run_sequences(demos, k, net_to_policy(net, task, region_inputs=regions))
    gen = torch.Generator().manual_seed(cfg["seed"])
    perm = torch.randperm(len(obs), generator=gen)
    n_hold = max(1, int(round(cfg["holdout"] * len(obs)))) if len(obs) > 1 else 0
    hold, train = perm[:n_hold], perm[n_hold:]
    opt = torch.optim.Adam(net.parameters(), lr=cfg["learning_rate"])
    total = cfg["epochs"] * -(-len(train) // cfg["batch_runs"])  # gradient steps
    if cfg["lr_schedule"] not in ("constant", "cosine"):
        raise ValueError(f"lr_schedule {cfg['lr_schedule']!r}: expected constant or cosine")
    # an exponential moving average of the weights is what is evaluated and exported: the
    # occupancy is sensitive to small changes of the policy, and SGD noise moves it between
    # epochs (the red/blue balance); the average removes most of that noise
    avg = torch.optim.swa_utils.AveragedModel(
        net, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(cfg["ema_decay"])
    )
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt,
        (lambda i: 0.5 * (1 + np.cos(np.pi * min(i, total) / total)))
        if cfg["lr_schedule"] == "cosine"
        else (lambda i: 1.0),
    )
    tb = tensorboard_logger(tensorboard)
    log = EvalLog(log_path, tb, step_key="epoch")
    crit = distilled_criterion(task, recurrent=True)
    best: tuple[float, dict[str, Any], Policy] | None = None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg["epochs"], unit="epoch", desc="recurrent BC", mininterval=1.0)
    reached_at = None
    confirmations: list[dict[str, Any]] = []
    updates = 0
    eval_keys = [
        f"{n}_{k}" for n in task.region_names for k in ("mean", "worst", "lambda_final_mean")
    ]
    eval_keys += ["js_to_demos", "demo_split_half_js", "margin"]
    for epoch in range(1, cfg["epochs"] + 1):
        order = train[torch.randperm(len(train), generator=gen)]
        losses = []
        for i in range(0, len(order), cfg["batch_runs"]):
            idx = order[i : i + cfg["batch_runs"]]
            loss = masked_nll(net, obs[idx], bins[idx], mask[idx])
            opt.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(net.parameters(), cfg["grad_clip"])
            opt.step()
            sched.step()
            avg.update_parameters(net)
            losses.append(float(loss.detach()))
            updates += 1
            if tb is not None:
                tb.record("train/nll", losses[-1])
                tb.dump(updates)
        ema = avg.module if cfg["ema_decay"] > 0 else net
        with torch.no_grad():
            held = float(masked_nll(ema, obs[hold], bins[hold], mask[hold])) if n_hold else np.nan
        row: dict[str, Any] = {
            "epoch": epoch,
            "wall_s": round(time.monotonic() - t_start, 2),
            "train_nll": round(float(np.mean(losses)), 5),
            "heldout_nll": round(held, 5),
        }
        if epoch % cfg["eval_every_epochs"] and epoch != cfg["epochs"]:
            row.update(dict.fromkeys(eval_keys, float("nan")), meets_criterion=False)
        else:
            policy = net_to_policy(ema, task, region_inputs=regions)

            def judge(seed: int, pol: Policy = policy) -> dict[str, Any]:
                return evaluation_row(
                    pol,
                    task,
                    demos,
                    cfg["eval_runs"],
                    cfg["eval_steps"],
                    cfg["js_max_runs"],
                    seed=seed,
                )

            row.update(judge(10_000 + epoch))
            if best is None or row["margin"] > best[0]:
                best = (row["margin"], dict(row), policy)
            if row["meets_criterion"] and reached_at is None:
                confirmed = True
                if cfg["stop_on_criterion"]:  # a stop needs the criterion on fresh seeds too
                    check = judge(CONFIRM_SEED + epoch)
                    confirmed = bool(check["meets_criterion"])
                    confirmations.append(
                        {"epoch": epoch, "margin": check["margin"], "meets_criterion": confirmed}
                    )
                if confirmed:
                    reached_at = {"epoch": epoch, "wall_s": row["wall_s"]}
        log.append(row)
        stop = reached_at is not None and cfg["stop_on_criterion"]
        if bar is not None:
            bar.update(1)
            fr = " ".join(
                f"{n} {row[f'{n}_mean']:.3f}/{row[f'{n}_worst']:.3f}"
                for n in task.region_names
                if not np.isnan(row[f"{n}_mean"])
            )
            bar.set_postfix_str(f"held-out NLL {held:.4f} {fr}")
        if stop:  # the evaluation that met it has the best margin (>= 0): it is exported
            break
    log.close()
    if bar is not None:
        bar.close()
    assert best is not None  # the last epoch is always evaluated
    _, selected, chosen = best
    train_info = {
        "algorithm": "sequence behavioural cloning (torch GRU, whole runs)",
        "config": cfg,
        "epochs": epoch,
        "demo_transitions": len(demos),
        "demo_runs": demos.runs,
        "demo_sha256": tr.custom_data.get("acrl.policy_sha256", ""),
        "selected": selected,
        "criterion": crit,
    }
    policy = Policy({**chosen.metadata, "training": train_info}, chosen.weights)
    report = {
        "kind": "recurrent",
        "demo_transitions": len(demos),
        "demo_runs": demos.runs,
        "heldout_runs": n_hold,
        "wall_s": round(time.monotonic() - t_start, 2),
        "selected": selected,
        "reached_criterion_at": reached_at,
        "history": log.history,
    }
    if cfg["stop_on_criterion"]:
        report["confirmations"] = confirmations
    return policy, report
