"""GAIL: the discriminator, the warm start and a short adversarial run, on a scripted expert."""

import numpy as np
import pytest
import torch

from acrl_policy.features import tile_indices
from acrl_sim.bag import Transitions
from acrl_sim.world import ConfigError, TaskConfig, World
from gail_trainer.distill import bc as bc_module
from gail_trainer.distill import checkpoints as checkpoints_module
from gail_trainer.distill import demos as demos_module
from gail_trainer.distill import discriminator, gail, schedules
from gail_trainer.distill import learner as learner_module
from gail_trainer.distill.demos import Demos, imitation_js
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.report.evaluation import occupancy_js, rollout

TASK = TaskConfig()


class ScriptedExpert:
    """Heads for the region with the larger lambda (noisy), lingers inside it: a cheap stand-in
    for a trained A-CRL expert with the same (s, lambda) -> unit action interface."""

    is_expert = True

    def act(self, states, lambdas, rng, deterministic=False):
        centers = np.array([r.center for r in TASK.regions])
        near = np.argmin(np.linalg.norm(states[:, None] - centers[None], axis=2), axis=1)
        far = 1 - near
        rows = np.arange(len(states))
        switch = lambdas[rows, far] > lambdas[rows, near] + 1.0  # hysteresis
        target = centers[np.where(switch, far, near)]
        d = target - states
        dist = np.linalg.norm(d, axis=1, keepdims=True)
        inside = dist < 1.5
        noise = rng.normal(size=states.shape)
        a = np.where(inside, 0.3 * d + noise, d / np.maximum(dist, 1e-9) + 0.3 * noise)
        return a / np.linalg.norm(a, axis=1, keepdims=True)


class RandomPolicy:
    is_expert = False

    def act(self, states, lambdas, rng, deterministic=False):
        th = rng.uniform(0, 2 * np.pi, len(states))
        return np.stack([np.cos(th), np.sin(th)], axis=1)


def as_transitions(policy, runs, steps, seed):
    ro = rollout(policy, TASK, runs, steps, seed=seed, keep_actions=True)
    flat = {
        k: getattr(ro, k).transpose(1, 0, 2).reshape(-1, getattr(ro, k).shape[2])
        for k in ("states", "actions", "rewards", "lambdas")
    }
    n = runs * steps
    run, step = np.repeat(np.arange(runs), steps), np.tile(np.arange(steps), runs)
    done = step == steps - 1
    nxt = np.where(done[:, None], np.nan, np.roll(flat["states"], -1, axis=0))
    return Transitions(
        flat["states"],
        flat["lambdas"],
        flat["actions"],
        flat["rewards"].astype(np.float64),
        nxt,
        run,
        step,
        done[:n],
        TASK.region_names,
    )


@pytest.fixture(scope="module")
def demos():
    return as_transitions(ScriptedExpert(), 40, 500, seed=1)


def cfg(**over):
    c = load_profile(config_dir() / "gail.yaml", "default")
    c.update(
        eval_runs=20,
        eval_steps=1000,
        js_runs=20,
        num_envs=32,
        episode_steps=500,
        eval_every=10**9,
    )
    c.update(over)
    return c


def test_scripted_expert_demos_are_usable(demos):
    frac = demos.rewards.mean(0)
    assert (frac > 0.3).all(), frac  # it visits both regions


@pytest.mark.parametrize("tiles", [None, {"tilings": 4, "cells": 25}])
def test_discriminator_separates_expert_from_random_on_held_out_pairs(demos, tiles):
    torch.manual_seed(0)
    d = Demos(demos, TASK)
    rnd = Demos(as_transitions(RandomPolicy(), 40, 500, seed=2), TASK)
    xe = discriminator.disc_inputs(d.obs, d.actions, None)
    xr = discriminator.disc_inputs(rnd.obs, rnd.actions, None)
    half = len(xe) // 2
    disc = discriminator.Discriminator(xe[:half].numpy(), [64, 64], tiles=tiles)
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    discriminator.train_discriminator(
        disc, opt, xe[:half], xr[:half], 300, 512, 0.1, torch.Generator().manual_seed(0)
    )
    with torch.no_grad():
        acc = 0.5 * ((disc(xe[half:]) > 0).float().mean() + (disc(xr[half:]) < 0).float().mean())
    assert acc > 0.65, float(acc)  # chance is 0.5 (+- 0.005 on 20,000 held-out pairs)


def test_a_discriminator_that_sees_the_step_tells_runs_played_backwards(demos):
    """``disc_sees_time``: runs that spend their first half in red and their second in blue,
    against the same runs played backwards, are the same occupancy: D(s, a) cannot tell them
    apart, D(s, a, t) can. Trained on 20 runs of each, judged on 20 others."""
    d = Demos(demos, TASK)
    x = discriminator.expert_inputs(d, cfg(disc_sees_time=True))
    np.testing.assert_allclose(x[:, 4].numpy(), d.step / d.steps_per_run, rtol=1e-6)
    rng = np.random.default_rng(0)
    runs, steps = 40, 500
    t = np.tile(np.arange(steps), runs)
    first = t < steps // 2
    centers = np.array([r.center for r in TASK.regions])
    where = np.where(first[:, None], centers[0], centers[1]) + rng.normal(0, 0.7, (len(t), 2))
    obs = where / TASK.size
    th = rng.uniform(0, 2 * np.pi, len(t))
    act = np.stack([np.cos(th), np.sin(th)], axis=1)
    train, test = np.arange(len(t)) < len(t) // 2, np.arange(len(t)) >= len(t) // 2
    accuracy = {}
    for sees_time in (False, True):
        torch.manual_seed(0)
        xe = discriminator.disc_inputs(
            obs, act, None, steps=t if sees_time else None, run_steps=steps
        )
        back = steps - 1 - t if sees_time else None
        xl = discriminator.disc_inputs(obs, act, None, steps=back, run_steps=steps)
        disc = discriminator.Discriminator(xe[train].numpy(), [64, 64])
        opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
        gen = torch.Generator().manual_seed(0)
        discriminator.train_discriminator(disc, opt, xe[train], xl[train], 200, 512, 0.0, gen)
        with torch.no_grad():
            le, ll = disc(xe[test]), disc(xl[test])
        accuracy[sees_time] = float(0.5 * ((le > 0).float().mean() + (ll < 0).float().mean()))
    assert accuracy[False] < 0.51 and accuracy[True] > 0.9, accuracy
    # the learner's side: the steps logged with its pairs are those of its episodes
    env = learner_module.DirectionVecEnv(4, TASK, 16, 50, d, 0.0, 0)
    env.seed(0)
    env.reset()
    for _ in range(120):
        env.step(np.zeros(4, dtype=np.int64))
    steps = env.take_samples()[3]
    np.testing.assert_array_equal(steps, np.repeat(np.arange(120) % 50, 4))


def test_bc_warm_start_lowers_js_to_the_demos(demos):
    _, cold = gail.train_gail(
        cfg(bc_epochs=0, total_steps=2048, n_steps=64), TASK, demos, progress=False
    )
    _, warm = gail.train_gail(
        cfg(bc_epochs=20, bc_batch_size=256, total_steps=2048, n_steps=64),
        TASK,
        demos,
        progress=False,
    )
    assert warm["bc"]["bc_final_nll"] < warm["bc"]["bc_uniform_nll"] - 0.1
    assert warm["start"]["js_to_demos"] < 0.5 * cold["start"]["js_to_demos"], (warm, cold)


def test_short_gail_run_lowers_js_from_its_start(demos):
    # plain occupancy GAIL from a random MLP learner (no warm start), a small budget
    c = cfg(
        tilings=0,
        actor_net_arch=[64, 64],
        n_steps=64,
        gamma=0.99,
        target_kl=0.0,
        reward_form="gail",
        disc_batch_size=1024,
        disc_replay=1,
        bc_epochs=0,
        total_steps=120_000,
        eval_every=25_000,
        learning_rate=1e-3,
        n_epochs=10,
        ent_coef=0.01,
        grad_penalty=0.0,
        disc_updates=8,
        episode_steps=200,
        disc_sees_lambda=False,
        keep_best=False,
    )
    policy, rep = gail.train_gail(c, TASK, demos, progress=False)
    start = rep["start"]["js_to_demos"]
    during = min(h["js_to_demos"] for h in rep["history"][1:])
    assert during < 0.7 * start, [h["js_to_demos"] for h in rep["history"]]
    # the last row is the export's own evaluation, though 120k steps are no multiple of 25k
    last = rep["history"][-1]
    assert last["env_steps"] == rep["env_steps"] > 100_000 + c["eval_every"] // 2, last
    again = demos_module.evaluation_row(
        policy, TASK, Demos(demos, TASK), 20, 1000, 20, 10_000 + len(rep["history"]) - 1
    )
    assert [again[k] for k in ("red_mean", "blue_mean", "js_to_demos")] == [
        last[k] for k in ("red_mean", "blue_mean", "js_to_demos")
    ], (again, last)
    # the exported file is the final learner and acts at unit length
    s = np.random.default_rng(0).uniform(0, 10, (50, 2))
    a = policy.act(s, None, np.random.default_rng(1))
    np.testing.assert_allclose(np.linalg.norm(a, axis=1), 1.0)


def test_same_seed_same_policy(demos):
    c = cfg(bc_epochs=1, total_steps=4096, n_steps=64)
    p1, rep = gail.train_gail(c, TASK, demos, progress=False)
    p2, _ = gail.train_gail(c, TASK, demos, progress=False)
    for k in p1.weights:
        np.testing.assert_array_equal(p1.weights[k], p2.weights[k])
    # keep_best: the start is always among the confirmed, and the export is one of them
    assert [r["env_steps"] for r in rep["confirmation"]][0] == 0
    assert rep["selected"] in rep["confirmation"]
    assert p1.metadata["training"]["selected"] == rep["selected"]


def test_occupancy_js_bounds():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 5, (5000, 2))
    assert occupancy_js(a, a, 10.0) == 0.0
    assert occupancy_js(a, a + 5.0, 10.0) == pytest.approx(1.0)  # disjoint supports


def test_asymmetric_critic_keeps_the_exported_policy_position_only(demos):
    c = cfg(
        bc_epochs=2,
        total_steps=4096,
        n_steps=64,
        critic_sees_lambda=True,
        tilings=0,
        actor_net_arch=[64, 64],
    )
    policy, rep = gail.train_gail(c, TASK, demos, progress=False)
    assert policy.weights["hidden.0.weight"].shape == (64, 2)
    # the actor ignores lambda: the exported pi(s) gives the learner's own probabilities
    env = learner_module.DirectionVecEnv(
        4, TASK, c["directions"], 10, Demos(demos, TASK), 1.0, 0, observe_lambda=True
    )
    env.seed(0)
    obs = env.reset()
    assert obs.shape == (4, 4) and (obs[:, 2:] > 0).any()  # started from demo lambdas
    model = learner_module.make_ppo(c, env)
    with torch.no_grad():
        p_lam = model.policy.get_distribution(torch.as_tensor(obs)).distribution.probs
        zeroed = obs.copy()
        zeroed[:, 2:] = 0.0
        p_zero = model.policy.get_distribution(torch.as_tensor(zeroed)).distribution.probs
    np.testing.assert_allclose(p_lam.numpy(), p_zero.numpy(), atol=1e-7)
    exported = learner_module.ppo_to_policy(model, TASK, c["directions"])
    np.testing.assert_allclose(
        exported.direction_probabilities(obs[:, :2]), p_lam.numpy(), atol=1e-5
    )


def test_discriminator_inputs_follow_the_options(demos):
    d = Demos(demos, TASK)
    n = len(d)
    assert discriminator.expert_inputs(d, cfg(disc_sees_lambda=False)).shape == (n, 4)  # s, a
    assert discriminator.expert_inputs(d, cfg(disc_sees_lambda=True)).shape == (
        n,
        6,
    )  # s, a, lambda
    x = discriminator.expert_inputs(d, cfg(disc_sees_lambda=True, disc_sees_action=False))
    assert x.shape == (n, 4)  # s, lambda
    np.testing.assert_allclose(
        x[:, 2:].numpy(), d.lambdas / TASK.augmentation.lambda_scale, rtol=1e-6
    )
    # a short state-only run trains end to end
    _, rep = gail.train_gail(
        cfg(disc_sees_action=False, bc_epochs=1, total_steps=4096, n_steps=64),
        TASK,
        demos,
        progress=False,
    )
    assert rep["env_steps"] >= 4096


def test_a_tile_coded_learner_exports_the_probabilities_it_trained_with(demos, tmp_path):
    from acrl_policy.policy_file import load_policy, save_policy

    c = cfg(tilings=3, tile_cells=10, actor_net_arch=[], bc_epochs=1, bc_learning_rate=0.01)
    env = learner_module.DirectionVecEnv(4, TASK, c["directions"], 10, Demos(demos, TASK), 0.0, 0)
    model = learner_module.make_ppo(c, env)
    bc_module.bc_warm_start(model, Demos(demos, TASK), c["directions"], 1, 256, 0.01, 0, TASK)
    obs = np.random.default_rng(0).uniform(0, 1, (500, 2)).astype(np.float32)
    obs[:3] = [[0, 0], [1, 1], [0.3, 1]]  # the walls
    with torch.no_grad():
        p = model.policy.get_distribution(torch.as_tensor(obs)).distribution.probs.numpy()
    path = save_policy(
        learner_module.ppo_to_policy(model, TASK, c["directions"]), tmp_path / "t.json"
    )
    exported = load_policy(path, task=TASK)
    assert exported.metadata["architecture"]["position_tiles"] == {"tilings": 3, "cells": 10}
    assert exported.metadata["architecture"]["obs_dim"] == 3 * 121
    np.testing.assert_allclose(exported.direction_probabilities(obs), p, atol=1e-5)
    assert np.abs(p - 1 / c["directions"]).max() > 0.05  # BC moved it off uniform


def test_bc_of_the_tile_learner_beats_the_mlp_learner_on_held_out_nll():
    # a fixed small demo set, 100 runs of 500 steps; every 10th run is held out
    d = Demos(as_transitions(ScriptedExpert(), 100, 500, seed=1), TASK)
    nll = {}
    for name, over in (
        ("mlp", {"tilings": 0, "actor_net_arch": [64, 64], "bc_learning_rate": 0.001}),
        ("tiles", {}),  # the default profile's learner
    ):
        c = cfg(**over)
        model = learner_module.make_ppo(
            c, learner_module.DirectionVecEnv(4, TASK, 16, 10, d, 0.0, 0)
        )
        bc = bc_module.bc_warm_start(model, d, 16, 3, 1024, c["bc_learning_rate"], 0, TASK)
        assert bc["heldout_transitions"] == 5000
        nll[name] = bc["bc_heldout_nll"]
    # measured when written: 2.521 against 2.682 (uniform 2.773)
    assert nll["tiles"] < nll["mlp"] - 0.05, nll


def test_on_a_small_budget_the_adversarial_stage_lowers_js_from_its_bc_start(demos):
    # a coarse warm start (3 BC epochs on 40 runs), then GAIL alone: no BC term in its updates
    c = cfg(
        tile_cells=10,
        bc_epochs=3,
        bc_anchor_updates=0,
        total_steps=65536,
        eval_every=16384,
        keep_best=False,
    )
    _, rep = gail.train_gail(c, TASK, demos, progress=False)
    start = rep["start"]["js_to_demos"]
    during = [h["js_to_demos"] for h in rep["history"][1:]]
    # measured when written: 0.116 at the start, 0.087 at best (3 seeds: ratio 0.74-0.76)
    assert min(during) < 0.85 * start, (start, during)


def test_a_lucky_evaluation_does_not_export_a_checkpoint_worse_than_the_start(demos):
    """``keep_best``: the start and the ``confirm_top`` best single evaluations are evaluated
    again on the same fresh seeds, and the best there is exported."""
    from acrl_policy.policy_file import Policy

    c = cfg(tile_cells=10, confirm_top=1, confirm_repeats=2)
    d = Demos(demos, TASK)
    model = learner_module.make_ppo(c, learner_module.DirectionVecEnv(4, TASK, 16, 10, d, 0.0, 0))
    bc_module.bc_warm_start(model, d, 16, 2, 1024, c["bc_learning_rate"], 0, TASK)
    start = learner_module.ppo_to_policy(model, TASK, 16)
    # uniform directions: a random walk, far from the demos' occupancy
    uniform = {k: 0.0 * v if k.startswith("logits") else v for k, v in start.weights.items()}
    checkpoints = [  # single evaluations that got it backwards
        ({"env_steps": 0, "margin": -0.3}, start.weights),
        ({"env_steps": 100, "margin": 0.2}, uniform),
        ({"env_steps": 200, "margin": 0.1}, uniform),
    ]
    chosen, rows = checkpoints_module.select_checkpoint(c, TASK, d, checkpoints, start.metadata)
    assert chosen == 0 and [r["checkpoint"] for r in rows] == [0, 1]  # the start, the top 1
    assert [r["evaluated_margin"] for r in rows] == [-0.3, 0.2]
    assert rows[0]["margin"] > rows[1]["margin"] + 0.1, rows
    assert rows[0]["js_to_demos"] < 0.5 * rows[1]["js_to_demos"], rows
    # the confirmation is the same seeds for each: the same rows again, and its imitation JS
    # is the mean of confirm_repeats rollouts against the demos, each of the yardstick's size
    assert checkpoints_module.select_checkpoint(c, TASK, d, checkpoints, start.metadata) == (
        chosen,
        rows,
    )
    im = [
        imitation_js(Policy(start.metadata, start.weights), TASK, d, s, c["js_runs"])
        for s in (checkpoints_module.CONFIRM_SEED + 1, checkpoints_module.CONFIRM_SEED + 2)
    ]
    assert rows[0]["js_to_demos"] == round(np.mean([x["imitation_js"] for x in im]), 5)
    assert rows[0]["js_to_demos_max"] == round(max(x["imitation_js"] for x in im), 5)
    # without the confirmation, the best single evaluation is exported
    assert checkpoints_module.select_checkpoint(
        {**c, "confirm_repeats": 0}, TASK, d, checkpoints, {}
    ) == (
        1,
        [],
    )
    # a wider confirmation takes the next best too
    _, rows = checkpoints_module.select_checkpoint(
        {**c, "confirm_top": 2}, TASK, d, checkpoints, start.metadata
    )
    assert [r["checkpoint"] for r in rows] == [0, 1, 2]


def test_stop_on_criterion_ends_at_the_first_evaluation_its_confirmation_meets(demos, monkeypatch):
    """``stop_on_criterion``: an evaluation that meets the criterion is confirmed on fresh seeds;
    training ends at the first one whose confirmation holds, and that checkpoint is exported,
    its weights the learner's at that step (evaluations sit between an update and the next
    rollout)."""
    real = demos_module.evaluation_row
    confirmations = []

    def met_from_the_second(policy, task, d, runs, steps, js_runs, seed, repeats=1):
        row = real(policy, task, d, runs, steps, js_runs, seed, repeats)
        if repeats > 1:  # a confirmation: the first fails, the next holds
            confirmations.append(seed)
            met = len(confirmations) >= 2
        else:  # periodic: from the second after the start's (10,000) on
            met = seed >= 10_002
        return row | {"meets_criterion": met, "margin": 0.01 if met else -0.01}

    # the periodic evaluations (gail) and the confirmations (checkpoints)
    monkeypatch.setattr(gail, "evaluation_row", met_from_the_second)
    monkeypatch.setattr(checkpoints_module, "evaluation_row", met_from_the_second)
    rollout = 32 * 64
    c = cfg(
        bc_epochs=1,
        n_steps=64,
        eval_every=rollout,
        total_steps=10 * rollout,
        stop_on_criterion=True,
        confirm_repeats=2,
    )
    policy, rep = gail.train_gail(c, TASK, demos, progress=False)
    assert [h["env_steps"] for h in rep["history"]] == [0, rollout, 2 * rollout, 3 * rollout]
    checks = rep["stop_checks"]
    assert [(r["env_steps"], r["meets_criterion"]) for r in checks] == [
        (2 * rollout, False),
        (3 * rollout, True),
    ]
    assert confirmations == [checkpoints_module.CONFIRM_SEED] * 2
    assert rep["stopped_at"] == rep["env_steps"] == 3 * rollout
    assert rep["selected"] == checks[-1] and rep["confirmation"] == checks
    assert policy.metadata["training"]["env_steps"] == 3 * rollout
    # the export is the learner after three rollouts: what a run of that budget ends with
    plain, _ = gail.train_gail(
        {**c, "stop_on_criterion": False, "keep_best": False, "total_steps": 3 * rollout},
        TASK,
        demos,
        progress=False,
    )
    for k in plain.weights:
        np.testing.assert_array_equal(policy.weights[k], plain.weights[k])
    # met, but not by stop_margin: no stop check, and it runs its budget
    _, rep = gail.train_gail({**c, "stop_margin": 0.02}, TASK, demos, progress=False)
    assert rep["stopped_at"] is None and rep["stop_checks"] == []
    assert rep["env_steps"] == 10 * rollout
    # never met: it runs its budget and selects as before
    monkeypatch.setattr(gail, "evaluation_row", real)
    monkeypatch.setattr(checkpoints_module, "evaluation_row", real)
    _, rep = gail.train_gail({**c, "total_steps": 2 * rollout}, TASK, demos, progress=False)
    assert rep["stopped_at"] is None and rep["env_steps"] == 2 * rollout


def test_ppo_steps_at_the_learning_rate_schedule(demos):
    """``lr_knots``: PPO's rate goes log-linearly from ``learning_rate`` at step 0 through each
    knot and is held after the last; without knots it is constant; a malformed list is one
    ConfigError, before PPO is built."""
    env = learner_module.DirectionVecEnv(4, TASK, 16, 10, demos, 0.0, 0)
    knots = [[200, 1e-4], [400, 1e-4], [600, 1e-5]]
    model = learner_module.make_ppo(cfg(learning_rate=1e-2, lr_knots=knots, total_steps=1000), env)
    steps = [0, 100, 200, 300, 400, 500, 600, 1000]
    rates = [model.lr_schedule(1.0 - s / 1000) for s in steps]
    np.testing.assert_allclose(rates, [1e-2, 1e-3, 1e-4, 1e-4, 1e-4, 10**-4.5, 1e-5, 1e-5])
    constant = learner_module.make_ppo(cfg(learning_rate=1e-2), env)
    assert [constant.lr_schedule(p) for p in (1.0, 0.0)] == [1e-2, 1e-2]
    # a learner step's rate is the same to the bit whatever the budget, with the progress as
    # SB3 computes it (1 - steps / total); the scratch profile's knots, after every rollout
    scratch = [[3_000_000, 1e-4], [5_000_000, 1e-4], [6_000_000, 3e-5]]
    at = {
        total: schedules.learning_rate_schedule(
            cfg(learning_rate=1e-2, lr_knots=scratch, total_steps=total)
        )
        for total in (3_000_000, 4_000_000, 6_000_000)
    }
    for n in range(16_384, 3_000_000, 16_384):
        rates = {total: f(1.0 - float(n) / float(total)) for total, f in at.items()}
        assert len(set(rates.values())) == 1, (n, rates)
    for bad in ([[0, 1e-3]], [[500, 1e-3], [300, 1e-4]], [[100, 0.0]], [[100]], [5]):
        with pytest.raises(ConfigError, match="lr_knots"):
            schedules.learning_rate_schedule(cfg(lr_knots=bad))


def test_the_discount_changes_at_its_knots_rollout_by_rollout(demos, monkeypatch):
    """``gamma_knots``: each rollout is discounted with the gamma of the learner step it starts
    at. With gamma 0 the returns PPO fits are the rewards themselves (the truncation bootstrap
    included); after the knot they are not. A malformed list is one ConfigError."""
    seen, end = [], gail.GailCallback._on_rollout_end

    def record(self):
        buf = self.model.rollout_buffer
        same = np.allclose(buf.returns, buf.rewards, rtol=0, atol=1e-5)  # returns = A + V
        seen.append((self.num_timesteps, buf.gamma, same))
        end(self)

    monkeypatch.setattr(gail.GailCallback, "_on_rollout_end", record)
    c = cfg(bc_epochs=0, bc_anchor_updates=0, num_envs=4, n_steps=16, batch_size=64)
    c.update(total_steps=320, gamma=0.0, gamma_knots=[[128, 0.5]], keep_best=False, eval_runs=4)
    c.update(episode_steps=24)  # truncations inside the rollouts
    gail.train_gail(c, TASK, demos, progress=False)
    assert seen == [(64, 0.0, True), (128, 0.0, True)] + [(t, 0.5, False) for t in (192, 256, 320)]
    for bad in ([[0, 0.5]], [[200, 0.9], [100, 0.5]], [[100, 1.5]], [[100]], [3]):
        with pytest.raises(ConfigError, match="gamma_knots"):
            schedules.discount_at(cfg(gamma_knots=bad))


def test_the_natural_actor_step_moves_a_rarely_visited_tile_as_far_as_a_frequent_one():
    """The same gradient per sample in two tiles: tile 0 is in every sample of every minibatch,
    tile 1 in one sample of one minibatch in 16 (its visits say so). Over 4 epochs of 16
    minibatches Adam moves tile 1's weights a quarter as far as tile 0's; the natural step,
    which divides each column by its expected count in a minibatch, about as far."""
    batch, g = 64, torch.tensor([1.0, -1.0])

    def moved(natural: bool) -> torch.Tensor:
        w, other = torch.nn.Parameter(torch.zeros(2, 2)), torch.nn.Parameter(torch.zeros(1))
        opt = (learner_module.TileNaturalStep if natural else torch.optim.Adam)([w, other], lr=1e-3)
        if natural:
            opt.attach(w, batch)
            opt.set_visits(np.array([1.0, 1.0 / (16 * batch)]))
        for _epoch in range(4):
            for minibatch in range(16):
                grad = torch.zeros(2, 2)
                grad[:, 0] = g  # batch samples of g / batch each
                if minibatch == 5:
                    grad[:, 1] = g / batch  # one sample
                w.grad, other.grad = grad, torch.ones(1)
                opt.step()
        assert other.detach().item() < 0  # the other parameters still take Adam's step
        return w.detach().abs()[0]

    adam, natural = moved(False), moved(True)
    assert adam[1] / adam[0] < 0.3, adam
    assert 0.7 < natural[1] / natural[0] < 1.3, natural


def test_a_natural_step_learner_takes_its_visits_from_the_rollout(demos):
    """``actor_step: natural``: PPO's optimizer steps the actor's tile weights per state, with
    the tiles' visits counted from the rollout it trains on; an actor not linear in tiles is
    refused before PPO is built."""
    env = learner_module.DirectionVecEnv(4, TASK, 16, 100, demos, 0.0, 0)
    c = cfg(actor_step="natural", n_steps=64, batch_size=64, n_epochs=2, total_steps=256)
    model = learner_module.make_ppo(c, env)
    opt, weight = model.policy.optimizer, model.policy.action_net.weight
    assert isinstance(opt, learner_module.TileNaturalStep) and opt.natural is weight
    before = weight.detach().clone()
    model.learn(256)
    visits = learner_module.tile_visits(model)
    assert visits.sum() == pytest.approx(c["tilings"])  # T active tiles per sample
    obs = model.rollout_buffer.observations.reshape(-1, 2)
    seen = np.unique(tile_indices(obs, c["tilings"], c["tile_cells"]))
    assert set(np.flatnonzero(visits)) == set(seen)
    assert not torch.equal(before, weight.detach())
    for bad in ({"tilings": 0}, {"actor_net_arch": [64]}):
        with pytest.raises(ConfigError, match="actor_step natural"):
            learner_module.make_ppo(cfg(actor_step="natural", **bad), env)


def test_rollout_stats_count_the_learners_time_and_reward_in_each_region(demos):
    """``rollout_stats``: the fraction of the rollout's steps in each region and the mean
    reward there and outside, as counted from the states the rewards were given at."""
    env = learner_module.DirectionVecEnv(8, TASK, 16, 50, Demos(demos, TASK), 0.0, 3)
    env.reward_fn = lambda obs, act, lam, t: obs[:, 0] - obs[:, 1]  # depends on where it is
    env.seed(3)
    env.reset()
    rng, world = np.random.default_rng(3), World(TASK)
    inside, rewards = [], []
    for _ in range(120):  # past an episode's end: the counts continue over resets
        before = env.states.copy()
        _, r, _, _ = env.step(rng.integers(16, size=8))
        inside.append(world.constraint_rewards(before))
        rewards.append(r)
    inside, rewards = np.concatenate(inside), np.concatenate(rewards).astype(np.float64)
    stats = env.rollout_stats()
    out = ~inside.any(axis=1)
    assert 0 < out.sum() < len(out)
    for i, name in enumerate(TASK.region_names):
        assert inside[:, i].any(), name
        assert stats[f"rollout_fraction_{name}"] == pytest.approx(inside[:, i].mean())
        assert stats[f"rollout_reward_{name}"] == pytest.approx(rewards[inside[:, i] > 0].mean())
    assert stats["rollout_reward_outside"] == pytest.approx(rewards[out].mean())
    assert env.rollout_stats()["rollout_fraction_red"] == 0.0  # reset by the call


def test_the_export_can_be_a_moving_average_of_the_actors_weights(demos):
    """``average_from``: evaluations and the export use the exponential moving average of the
    actor's weights (``average_decay`` per rollout), not the last learner; before the first
    average they use the learner."""
    c = cfg(average_from=1, average_decay=0.75)
    d = Demos(demos, TASK)
    model = learner_module.make_ppo(c, learner_module.DirectionVecEnv(4, TASK, 16, 10, d, 0.0, 0))
    disc = discriminator.Discriminator(discriminator.expert_inputs(d, c).numpy(), [8])
    cb = gail.GailCallback(c, TASK, d, disc, None, 0.0, None)
    cb.init_callback(model)
    learner = learner_module.ppo_to_policy(model, TASK, 16).weights
    assert all(np.array_equal(cb.policy(model).weights[k], v) for k, v in learner.items())
    net = model.policy.action_net
    for value in (1.0, -3.0, 5.0):  # the learner's logit weights after three rollouts
        with torch.no_grad():
            net.weight.fill_(value)
            net.bias.fill_(value)
        cb.update_average()
    averaged = cb.policy(model).weights
    assert set(averaged) == set(learner) == {"logits.weight", "logits.bias"}
    for k in averaged:
        np.testing.assert_allclose(averaged[k], 0.75 * (0.75 * 1.0 + 0.25 * -3.0) + 0.25 * 5.0)
    assert float(net.weight.detach()[0, 0]) == 5.0  # the learner itself is not changed


def test_direction_nll_is_small_where_a_policy_heads_one_way_and_log_k_where_it_is_uniform(demos):
    """``direction_nll`` (``bench/occupancy_bound.py``'s outside-the-regions line): a table
    counted from steps that all head east at one spot gives east a small NLL there, west a
    large one, and an unvisited cell log K; a policy file gives the NLL of its own
    probabilities (here the BC-fitted tile learner's, which the demos' own directions beat
    uniform on)."""
    from gail_trainer.distill.tabular import direction_nll, tabular_imitator

    east, west = np.array([[1.0, 0.0]]), np.array([[-1.0, 0.0]])
    spot, elsewhere = np.array([[5.1, 5.1]]), np.array([[0.5, 9.5]])
    table = tabular_imitator(np.repeat(spot, 100, 0), np.repeat(east, 100, 0), TASK)
    assert direction_nll(table, spot, east)[0] < 0.01
    assert direction_nll(table, spot, west)[0] > 10
    np.testing.assert_allclose(direction_nll(table, elsewhere, west), np.log(16))
    assert table.nll(spot, east) == pytest.approx(direction_nll(table, spot, east)[0])
    c = cfg(tilings=3, tile_cells=10, actor_net_arch=[], bc_epochs=1, bc_learning_rate=0.01)
    d = Demos(demos, TASK)
    env = learner_module.DirectionVecEnv(4, TASK, c["directions"], 10, d, 0.0, 0)
    model = learner_module.make_ppo(c, env)
    bc_module.bc_warm_start(model, d, c["directions"], 3, 256, 0.01, 0, TASK)
    policy = learner_module.ppo_to_policy(model, TASK, c["directions"])
    nll = direction_nll(policy, d.states, d.actions)
    assert nll.shape == (len(d),) and np.isfinite(nll).all()
    assert nll.mean() < np.log(16) - 0.05, nll.mean()


def test_direction_alignment_says_whether_d_tells_the_experts_directions_and_the_learner_follows(
    demos,
):
    """Outside the regions: an untrained D does not tell directions apart, one trained against
    random directions rates the expert's higher; a near-uniform learner gains nothing from that
    and has the uniform NLL, a BC-fitted one (heading where the expert heads) gains and has a
    lower NLL."""
    torch.manual_seed(0)
    d = Demos(demos, TASK)
    rnd = Demos(as_transitions(RandomPolicy(), 40, 500, seed=2), TASK)
    xe, xr = (discriminator.disc_inputs(x.obs, x.actions, None) for x in (d, rnd))
    disc = discriminator.Discriminator(xe.numpy(), [64, 64])
    c = cfg(tilings=3, tile_cells=10, actor_net_arch=[])
    env = learner_module.DirectionVecEnv(4, TASK, c["directions"], 10, d, 0.0, 0)
    model = learner_module.make_ppo(c, env)
    uniform = learner_module.ppo_to_policy(model, TASK, c["directions"])
    before = discriminator.direction_alignment(disc, uniform, d, c)
    assert abs(before["outside_d_margin"]) < 0.05, before
    opt = torch.optim.Adam(disc.parameters(), lr=1e-3)
    discriminator.train_discriminator(
        disc, opt, xe, xr, 300, 512, 0.0, torch.Generator().manual_seed(0)
    )
    trained = discriminator.direction_alignment(disc, uniform, d, c)
    assert trained["outside_d_margin"] > 0.5, trained
    assert abs(trained["outside_policy_d_margin"]) < 0.1 * trained["outside_d_margin"], trained
    assert trained["outside_direction_nll"] == pytest.approx(np.log(16), abs=0.01), trained
    bc_module.bc_warm_start(model, d, c["directions"], 3, 256, 0.01, 0, TASK)
    bc = learner_module.ppo_to_policy(model, TASK, c["directions"])
    follows = discriminator.direction_alignment(disc, bc, d, c)
    assert follows["outside_policy_d_margin"] > 0.3 * trained["outside_d_margin"], follows
    assert follows["outside_direction_nll"] < np.log(16) - 0.3, follows
    blind = discriminator.direction_alignment(disc, bc, d, {**c, "disc_sees_action": False})
    assert np.isnan(blind["outside_d_margin"]), blind
    assert blind["outside_direction_nll"] == follows["outside_direction_nll"], blind


@pytest.mark.parametrize(
    "learner",
    [
        {"tilings": 3, "tile_cells": 10, "actor_net_arch": []},
        {"tilings": 0, "actor_net_arch": [16], "critic_sees_lambda": True},
    ],
)
def test_a_run_can_start_from_a_policy_file_instead_of_bc(demos, tmp_path, learner):
    """``init_policy``: GAIL starts from a distilled pi(s) file's actor in place of the BC warm
    start (profile ``polish``): the start it evaluates and may export is that policy exactly,
    the file's sha256 is recorded, and a file that does not fit this learner is refused."""
    from acrl_policy.policy_file import load_policy, save_policy

    first = cfg(bc_epochs=1, total_steps=2048, n_steps=64, **learner)
    trained, _ = gail.train_gail(first, TASK, demos, progress=False)
    path = save_policy(trained, tmp_path / "start.json")
    c = cfg(bc_epochs=0, bc_anchor_updates=0, total_steps=2048, n_steps=64, **learner)
    c["init_policy"] = str(path)
    _, rep, start = gail.train_gail(c, TASK, demos, progress=False, return_start=True)
    saved = load_policy(path, task=TASK)
    assert set(start.weights) == set(saved.weights)
    for k, v in saved.weights.items():
        np.testing.assert_array_equal(start.weights[k], v)
    assert rep["init_policy"] == {"path": str(path), "sha256": saved.sha256}
    assert rep["start"]["env_steps"] == 0 and rep["confirmation"][0]["env_steps"] == 0
    with pytest.raises(ConfigError, match="set bc_epochs 0, not 1"):
        learner_module.init_actor_weights({**c, "bc_epochs": 1}, TASK)
    with pytest.raises(ConfigError, match="this learner's actor is"):
        learner_module.init_actor_weights({**c, "directions": 8}, TASK)
    with pytest.raises(ConfigError, match="init_policy: "):
        learner_module.init_actor_weights({**c, "init_policy": str(tmp_path / "none.json")}, TASK)
