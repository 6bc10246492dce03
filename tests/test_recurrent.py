"""The recurrent lambda-free policy: numpy inference, the file, sequence BC, the node, the swap."""

import json

import numpy as np
import pytest
import torch
from conftest import replay_into_policy_node
from test_gail import ScriptedExpert, as_transitions

from acrl_policy.policy_file import PolicyFileError, load_policy, save_policy
from acrl_policy.step_memory import StepMemory
from acrl_sim import bag
from acrl_sim import interfaces as itf
from acrl_sim.launch import NodeProcess, graph_env, wait_until
from acrl_sim.world import TaskConfig
from gail_trainer.distill import bc, learner, recurrent
from gail_trainer.distill.demos import BinnedActions, Demos, direction_bins
from gail_trainer.pipeline.profiles import config_dir, load_profile
from gail_trainer.pipeline.run_graph import run_graph
from gail_trainer.report.evaluation import evaluate, memory_probe, rollout

TASK = TaskConfig()


def random_recurrent(seed=0, hidden=16, region_inputs=False, head_hidden=0):
    torch.manual_seed(seed)
    net = recurrent.RecurrentDirectionNet(hidden, 16, 6 if region_inputs else 2, head_hidden)
    return net, recurrent.net_to_policy(net, TASK, region_inputs=region_inputs)


@pytest.fixture(scope="module")
def recurrent_file(tmp_path_factory):
    _, pol = random_recurrent(3, region_inputs=True)
    return save_policy(pol, tmp_path_factory.mktemp("rec") / "recurrent.json")


@pytest.mark.parametrize("k", [16, 32])
def test_binned_actions_keep_the_experts_bin_and_spread_uniformly_within_it(k):
    expert = ScriptedExpert()
    binned = BinnedActions(expert, k)
    rng = np.random.default_rng(0)
    states, lams = rng.uniform(0, 10, (20_000, 2)), rng.uniform(0, 5, (20_000, 2))
    a = expert.act(states, lams, np.random.default_rng(1))
    b = binned.act(states, lams, np.random.default_rng(1))  # the expert's draw, then the jitter
    np.testing.assert_allclose(np.linalg.norm(b, axis=1), 1.0)
    np.testing.assert_array_equal(direction_bins(b, k), direction_bins(a, k))
    assert not np.allclose(a, b)
    offset = np.mod(np.arctan2(b[:, 1], b[:, 0]), 2 * np.pi) / (2 * np.pi / k) % 1.0
    hist = np.histogram(offset, bins=4, range=(0, 1))[0] / len(offset)
    np.testing.assert_allclose(hist, 0.25, atol=0.02)  # uniform within the bin, not the centre


@pytest.mark.parametrize("region_inputs, head_hidden", [(False, 0), (True, 0), (True, 12)])
def test_numpy_inference_equals_the_torch_module_step_by_step(region_inputs, head_hidden):
    net, pol = random_recurrent(1, region_inputs=region_inputs, head_hidden=head_hidden)
    rng = np.random.default_rng(0)
    states = rng.uniform(0, 10, (3, 50, 2))  # 3 runs, 50 steps
    states[0, :10] = [2.5, 7.5] + 0.2 * np.arange(10)[:, None]  # through red's edge
    x = states / 10.0
    if region_inputs:  # written out here, independently of Policy.observe
        d = np.linalg.norm(states[..., None, :] - TASK.centers, axis=-1)
        x = np.concatenate([x, (d <= 2.0).astype(float), np.clip((d - 2.0) / 2.0, -1, 1)], -1)
    with torch.no_grad():
        logits, hs = net(torch.as_tensor(x, dtype=torch.float32))
    # the training path (the numpy scan, batch last, the head included) is the same function
    scan_logits, scan_hs = net(torch.as_tensor(x, dtype=torch.float32))
    assert scan_logits.requires_grad
    np.testing.assert_allclose(scan_logits.detach().numpy(), logits.numpy(), atol=1e-5)
    np.testing.assert_allclose(scan_hs.detach().numpy(), hs.numpy(), atol=1e-5)
    memory = pol.initial_memory(3)
    for t in range(50):
        h = pol.gru_step(pol.observe(states[:, t]), memory)
        np.testing.assert_allclose(h, hs[:, t].numpy(), atol=1e-5)
        obs = pol.observe(states[:, t])
        np.testing.assert_allclose(pol.memory_logits(obs, h), logits[:, t].numpy(), atol=1e-5)
        a = pol.act(states[:, t], None, deterministic=True, memory=memory)
        np.testing.assert_allclose(memory, h)  # act advanced the memory by exactly this step
        best = logits[:, t].argmax(-1).numpy()
        theta = (best + 0.5) * 2 * np.pi / 16
        np.testing.assert_allclose(a, np.stack([np.cos(theta), np.sin(theta)], 1), atol=1e-9)


def test_the_numpy_scan_is_torchs_gru_forward_and_backward():
    torch.manual_seed(4)
    gru = torch.nn.GRU(6, 24, batch_first=True)
    obs = torch.randn(5, 300, 6).requires_grad_()
    h0 = (0.5 * torch.randn(1, 5, 24)).requires_grad_()
    weight = torch.randn(5, 300, 24)  # a loss that weighs every step's state differently
    grads = []

    def scan():  # batch-last in and out
        return recurrent.gru_sequence(gru, obs.permute(1, 2, 0).contiguous(), h0).permute(2, 0, 1)

    for forward in (lambda: gru(obs, h0)[0], scan):
        gru.zero_grad()
        h0.grad = obs.grad = None
        hs = forward()
        (hs * weight).sum().backward()
        grads.append(
            [hs.detach().clone(), h0.grad.clone(), obs.grad.clone()]
            + [p.grad.clone() for p in gru.parameters()]
        )
    names = ["hs", "h0", "x", "w_ih", "w_hh", "b_ih", "b_hh"]
    for name, ref, got in zip(names, *grads, strict=True):
        scale = float(ref.abs().max())
        assert scale > 1e-3, name  # every gradient is exercised, none vanishes
        np.testing.assert_allclose(got.numpy(), ref.numpy(), atol=2e-5 * scale, err_msg=name)
    loss = scan().sum()
    loss.backward(retain_graph=True)
    with pytest.raises(RuntimeError, match="one backward per forward"):
        loss.backward()  # its buffers now hold the local derivatives: never a silent 2nd pass


@pytest.mark.parametrize("head_hidden", [0, 8])
def test_recurrent_file_round_trips_and_is_its_own_kind(tmp_path, head_hidden):
    _, pol = random_recurrent(2, region_inputs=True, head_hidden=head_hidden)
    path = save_policy(pol, tmp_path / "r.json")
    back = load_policy(path, 2)
    assert back.kind == "recurrent" and back.is_recurrent and not back.is_expert
    assert back.metadata["architecture"]["region_inputs"]["radii"] == [2.0, 2.0]
    assert json.loads(path.read_text())["observation"]["layout"] == ["x", "y"]
    s = np.random.default_rng(1).uniform(0, 10, (4, 2))
    m1, m2 = pol.initial_memory(4), back.initial_memory(4)
    for _ in range(20):
        a1 = pol.act(s, None, np.random.default_rng(5), memory=m1)
        a2 = back.act(s, None, np.random.default_rng(5), memory=m2)
        np.testing.assert_allclose(a1, a2, atol=1e-5)  # float32 on disk
    with pytest.raises(ValueError, match="needs memory"):
        back.act(s, None, np.random.default_rng(0))
    meta = json.loads(path.read_text())
    meta["kind"] = "distilled"  # a GRU posing as a memoryless policy
    path.write_text(json.dumps(meta))
    with pytest.raises(PolicyFileError, match="cannot have architecture"):
        load_policy(path)


def test_step_memory_counts_a_gap_and_never_absorbs_it():
    _, pol = random_recurrent(4)
    rng = np.random.default_rng(0)
    mem = StepMemory(pol, rng, deterministic=True)
    s = np.array([2.0, 3.0])
    assert mem.on_pose(3, s) == ("no_history", None)  # joined mid-run: no history from step 0
    assert mem.on_pose(0, s)[0] == "run_start"
    assert mem.on_pose(1, s)[0] == "acted"
    before = mem.memory.copy()
    assert mem.on_pose(1, s) == ("stale", None)
    assert mem.on_pose(3, s) == ("gap", None)  # step 2 is missing
    np.testing.assert_array_equal(mem.memory, before)  # not absorbed
    assert mem.on_pose(4, s) == ("no_history", None)  # stays invalid until a new run
    event, a = mem.on_pose(0, s)
    assert event == "run_start" and a is not None
    # the memory after step 0 of the new run equals a fresh one's
    fresh = pol.initial_memory(1)
    pol.act(s[None], None, rng, True, memory=fresh)
    np.testing.assert_allclose(mem.memory, fresh)


def test_evaluate_gives_each_run_a_fresh_memory_and_probes_it():
    _, pol = random_recurrent(5)
    one = rollout(pol, TASK, 1, 200, seed=0, deterministic=True, starts=[[4.0, 4.0]])
    two = rollout(pol, TASK, 2, 200, seed=0, deterministic=True, starts=[[4.0, 4.0], [4.0, 4.0]])
    np.testing.assert_array_equal(two.states[:, 0], one.states[:, 0])
    np.testing.assert_array_equal(two.states[:, 1], one.states[:, 0])
    summary, _ = evaluate(pol, TASK, 10, 300, seed=0)
    assert summary["criterion"]["name"] == "per run"
    assert summary["criterion"]["worst"] == {"red": 0.39, "blue": 0.39}
    probe = memory_probe(pol, TASK, runs=8, steps=400, every=4)
    assert set(probe["regions"]) == {"red", "blue"}
    assert len(probe["trace"]["lambda"][0]) == 100


@pytest.fixture(scope="module")
def scripted_demos():
    return as_transitions(ScriptedExpert(), 120, 600, seed=11)  # 120 runs x 600 steps


def test_sequence_bc_beats_memoryless_bc_of_the_same_budget_on_the_worst_run(scripted_demos):
    """The scripted expert switches regions by lambda: only a policy with memory can time it."""
    epochs = 30
    cfg = load_profile(config_dir() / "recurrent.yaml", "default")
    cfg.update(
        epochs=epochs,
        hidden_size=32,
        batch_runs=8,
        learning_rate=0.01,
        ema_decay=0.9,
        eval_every_epochs=epochs,
        eval_runs=20,
        eval_steps=600,
        js_max_runs=20,
    )
    rec, report = recurrent.train_recurrent(cfg, TASK, scripted_demos, progress=False)
    assert report["history"][-1]["heldout_nll"] < report["history"][0]["heldout_nll"]
    # memoryless BC with the same epochs over the same demos, the project's pi(s) learner
    gcfg = load_profile(config_dir() / "gail.yaml", "default")
    gcfg.update(num_envs=4, n_steps=8, batch_size=32)
    demos = Demos(scripted_demos, TASK)
    env = learner.DirectionVecEnv(4, TASK, 16, 100, demos, 0.0, 0)
    model = learner.make_ppo(gcfg, env)
    bc.bc_warm_start(model, demos, 16, epochs, 1024, 1e-3, 0)
    flat = learner.ppo_to_policy(model, TASK, 16)
    ev_rec, _ = evaluate(rec, TASK, 40, 3000, seed=1)  # runs 5 x the demos' length
    ev_flat, _ = evaluate(flat, TASK, 40, 3000, seed=1)
    worst = {
        k: min(r["worst"] for r in ev["regions"].values())
        for k, ev in (("recurrent", ev_rec), ("memoryless", ev_flat))
    }
    assert worst["recurrent"] > worst["memoryless"] + 0.1, (ev_rec["regions"], ev_flat["regions"])


@pytest.mark.graph
@pytest.mark.parametrize("stop", [True, False])
def test_stop_on_criterion_ends_at_the_first_evaluation_that_met_it_and_exports_it(
    scripted_demos, monkeypatch, stop
):
    """The real evaluations run; the criterion is declared met from epoch 4 on, so that the
    stop is tested apart from how long a training takes to meet it."""
    real = recurrent.evaluation_row

    def met_from_epoch_4(policy, task, demos, runs, steps, js_runs, seed):
        row = real(policy, task, demos, runs, steps, js_runs, seed)
        met = seed - 10_000 >= 4
        return {**row, "meets_criterion": met, "margin": (1.0 if met else -1.0) + 1e-3 * seed}

    monkeypatch.setattr(recurrent, "evaluation_row", met_from_epoch_4)
    cfg = load_profile(config_dir() / "recurrent.yaml", "default")
    cfg.update(
        epochs=8,
        hidden_size=8,
        batch_runs=30,
        eval_every_epochs=2,
        eval_runs=4,
        eval_steps=200,
        js_max_runs=10,
        stop_on_criterion=stop,
    )
    pol, report = recurrent.train_recurrent(cfg, TASK, scripted_demos, progress=False)
    epochs = [row["epoch"] for row in report["history"]]
    assert report["reached_criterion_at"]["epoch"] == 4
    assert epochs == list(range(1, 5 if stop else 9))
    assert pol.metadata["training"]["epochs"] == epochs[-1]
    # exported: the met evaluation at 4 when stopped there, else the best margin (epoch 8)
    assert report["selected"]["epoch"] == (4 if stop else 8)


def test_recurrent_node_reproduces_evaluate_and_its_lockstep_replay(
    installed, recurrent_file, tmp_path
):
    """The live graph with a recurrent file makes evaluate's trajectory from the same start;
    its recorded poses replayed in lock-step into a fresh policy node give the same actions."""

    steps, start = 300, (6.0, 3.5)
    run = run_graph(
        recurrent_file,
        steps,
        seed=0,
        deterministic=True,
        domain_id=206,
        start=start,
        record_bag=tmp_path / "live",
        expect_kind="recurrent",
        log_dir=tmp_path / "logs",  # a failure then quotes the nodes' logs
    )
    assert run.summary["check"]["max_lambda_error"] == 0.0
    live = bag.read_bag(tmp_path / "live", 2)
    pol = load_policy(recurrent_file, 2)
    ro = rollout(pol, TASK, 1, steps, deterministic=True, starts=[start], keep_actions=True)
    np.testing.assert_allclose(live.states, ro.states[:, 0], atol=1e-9)
    np.testing.assert_allclose(live.actions, ro.actions[:, 0], atol=1e-9)
    replayed = replay_into_policy_node(
        tmp_path / "live", recurrent_file, 207, "['/acrl/pose']", steps
    )
    assert replayed["action_steps"].tolist() == list(range(steps))
    np.testing.assert_allclose(replayed["actions"], live.actions, atol=1e-12)


@pytest.mark.graph
def test_a_gap_in_the_pose_stamps_is_counted_not_absorbed(installed, recurrent_file, domain_id):
    """Poses of steps 0, 1, 2, then 5 and 6: the node answers 0..2, counts the gap and answers
    nothing more until a new run starts at step 0, which it answers like a fresh node."""
    from acrl_sim.monitor import GraphMonitor

    env = graph_env(domain_id)  # authentication off: the test plays the sim
    monitor = GraphMonitor(TaskConfig().region_names, domain_id=domain_id, authenticate=False)
    answers = []  # every action, in arrival order (the monitor keeps increasing steps only)
    monitor.node.create_subscription(
        itf.Vector3Stamped,
        itf.ACTION_TOPIC,
        lambda m: answers.append((itf.stamp_ns(m.header.stamp), m.vector.x, m.vector.y)),
        itf.STEP_QOS,
    )
    node = NodeProcess(
        "acrl_policy",
        "policy_node",
        {"policy_file": str(recurrent_file), "deterministic": True, "authenticate": False},
        env=env,
    )
    pub = monitor.node.create_publisher(itf.PoseStamped, itf.POSE_TOPIC, itf.STEP_QOS)
    period = 100_000_000

    def diag():
        return monitor.snapshot().diagnostics.get("policy_node", {})

    try:
        assert wait_until(lambda: pub.get_subscription_count() >= 2, 30.0), "no policy node"
        for step, x in [(0, 1.0), (1, 1.5), (2, 2.0), (5, 3.5), (6, 4.0)]:
            pub.publish(itf.make_pose(x, 1.0, itf.step_stamp(step, period)))
        assert wait_until(lambda: diag().get("dropped_pose_without_history") == 1, 20.0), diag()
        assert len(answers) == 3
        pub.publish(itf.make_pose(1.0, 1.0, itf.step_stamp(0, period)))  # a new run
        assert wait_until(lambda: len(answers) >= 4 and diag().get("run_starts") == 2, 20.0)
    finally:
        node.stop()
        final = diag()
        monitor.close()
    assert final["dropped_pose_gap"] == 1, final
    assert [t // period for t, _, _ in answers] == [0, 1, 2, 0]  # nothing for steps 5 and 6
    assert answers[3][1:] == answers[0][1:]  # the new run starts from a fresh memory
