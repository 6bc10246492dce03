"""Faults on the live graph: floods of bad messages, lost messages, nodes killed and restarted.

Every step message carries its step (and the arrays their run), and every node pairs by step:
the runs here are checked offline against the cores, step by step, from the recorded bag.
"""

import math
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import self_closing_recorder, wait_closed
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

from acrl_policy.policy_file import load_policy
from acrl_sim import bag
from acrl_sim import interfaces as itf
from acrl_sim.launch import NodeProcess, graph_env, share_file, wait_until
from acrl_sim.world import TaskConfig, World
from dual_updater.dual import dual_trajectory
from gail_trainer.pipeline.run_graph import run_graph

pytestmark = pytest.mark.graph

TASK = TaskConfig()
PERIOD_NS = 100_000_000  # the graph's default step_period


def check_bag_offline(path, policy_file, steps):
    """The recorded run is exact: every step once, s' = f(s, a), lambda = Algorithm 2 on the
    recorded rewards, and each action is the deterministic policy's answer to (s_t, lambda_t)."""
    tr = bag.read_bag(path, 2)
    assert tr.step.tolist() == list(range(steps))
    world = World(TASK)
    np.testing.assert_allclose(world.step(tr.states[:-1], tr.actions[:-1]), tr.states[1:], 0, 1e-12)
    np.testing.assert_array_equal(tr.rewards, world.constraint_rewards(tr.states))
    np.testing.assert_allclose(tr.lambdas, dual_trajectory(tr.rewards, [0.4, 0.4]), 0, 1e-12)
    policy = load_policy(policy_file, task=TASK)
    answers = policy.act(tr.states, tr.lambdas, np.random.default_rng(0), deterministic=True)
    wrong = np.flatnonzero(np.abs(answers - tr.actions).max(axis=1) > 1e-9)
    assert not len(wrong), f"{len(wrong)} actions do not answer (s_t, lambda_t): {wrong[:5]}"
    return tr


def publish_all(pub, msgs, timeout: float = 120.0) -> int:
    """Publish every message through a keep-all reliable writer, waiting out back-pressure.

    A keep-all writer whose history is full of samples a slow reader has not acknowledged
    refuses a write after FastDDS's blocking time (``RCLError: cannot publish data``; seen in
    CI with the cores busy). The refused sample is not in the history, so it is sent again.
    Returns how many writes were refused; raises if the readers stop acknowledging."""
    refused, deadline = 0, time.monotonic() + timeout
    for m in msgs:
        while True:
            try:
                pub.publish(m)
                break
            except _rclpy.RCLError:
                refused += 1
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.01)
    return refused


def bad_lambdas(run_id: int, n: int):
    """``n`` bad multipliers of every kind a node must drop (cycled)."""
    names = TASK.region_names
    kinds = [
        itf.make_values([1.0, 2.0, 3.0], ["a", "b", "c"], run_id, 5, PERIOD_NS),  # 3 regions
        itf.make_values([math.nan, 0.0], names, run_id, 6, PERIOD_NS),  # not finite
        itf.make_values([-1.0, 0.0], names, run_id, 7, PERIOD_NS),  # negative
        itf.make_values([1.0, 1.0], names, run_id + 1, 8, PERIOD_NS),  # another run, step > 0
        itf.make_values([1.0, 1.0], names, run_id, 9, PERIOD_NS),  # stamped as another step
    ]
    kinds[-1].header.stamp = itf.step_stamp(10, PERIOD_NS)
    return [kinds[i % len(kinds)] for i in range(n)]


def test_finding_11_a_flood_of_bad_lambdas_at_full_speed_is_counted_and_lambda_t_used(
    installed, random_expert, domain_id, tmp_path
):
    """Before: the policy paired the k-th pose with the k-th lambda. A flood overflowed the
    1,000-deep reader queues, a lost lambda shifted the pairing for the rest of the run
    (lambda_{t+1} used for s_t in 3 of 4 floods), and only 39-77 % of the bad messages were
    counted. Now lambda carries its step and is paired by it, the readers keep every message
    (keep-all), and every bad message that reached the policy is counted."""
    steps, flood = 3000, 10_000
    sent = {}

    def flood_lambda(monitor):
        # a keep-all writer: DDS delivers all of it, so the policy must count exactly `flood`
        qos = itf.QoSProfile(
            history=itf.HistoryPolicy.KEEP_ALL,
            reliability=itf.ReliabilityPolicy.RELIABLE,
            durability=itf.DurabilityPolicy.TRANSIENT_LOCAL,  # as the graph's readers request
        )
        pub = monitor.node.create_publisher(itf.StepValues, itf.LAMBDA_TOPIC, qos)
        assert wait_until(lambda: pub.get_subscription_count() >= 3, 30)  # policy, rec., monitor
        # the sim was held (hold_start): the flood meets the run near its start however long
        # discovery took (CI once saw 2,624 of 3,000 steps gone before it)
        monitor.release_start()
        assert wait_until(lambda: monitor.run is not None, 30), "no lambda from the graph"
        # the policy must know the run first: until it has seen one lambda of the run, a
        # well-formed lambda of another run is one of a run it joins (finding 5's limit)
        assert wait_until(lambda: monitor.counts()["actions"] > 0, 30), "no action yet"
        msgs = bad_lambdas(monitor.run, flood)
        sent["from_step"] = monitor.counts()["actions"]  # the monitor lags: at least this far
        # as fast as DDS takes them, while the graph runs on
        sent["refused"] = publish_all(pub, msgs)

        def counted() -> int:
            return monitor.snapshot().diagnostics.get("policy_node", {}).get("dropped_lambda", 0)

        # the policy keeps serving after the sim's last step, so it can be asked what it counted
        wait_until(lambda: counted() >= flood, 120)

    # authentication off: the nodes' own checks and pairing by step are what is tested (with
    # it on, the flood is refused before them, unauthenticated: tests/test_attacks.py)
    run = run_graph(
        random_expert,
        steps,
        seed=4,
        deterministic=True,
        domain_id=domain_id,
        log_dir=tmp_path,
        record_bag=tmp_path / "flooded",
        monitor_hook=flood_lambda,
        hold_start=True,
        authenticate=False,
        timeout=600,
    )
    # the whole flood hit the run under way: the policy had answered a step before it, and
    # counted all of it while steps were left to answer (its own counters, in one message)
    assert sent["from_step"] > 0, sent
    policy_counts = [
        (c.get("dropped_lambda", 0), c.get("actions", 0))
        for name, c in run.recording.diagnostics_history
        if name == "policy_node"
    ]
    mid_run = [a for d, a in policy_counts if d == flood and a < steps]
    assert mid_run, f"flood not counted before the last step: {policy_counts[-4:]}, {sent}"
    diag = run.recording.diagnostics["policy_node"]
    assert diag["dropped_lambda"] == flood, (diag, sent)
    assert diag["actions"] >= steps
    check_bag_offline(tmp_path / "flooded", random_expert, steps)
    assert "dropped lambda message" in (tmp_path / "policy_node.log").read_text()


class Graph:
    """The lock-step graph and a recorder as separate processes, each restartable with the
    same command, for fault injection."""

    def __init__(self, policy_file, steps, domain, logs, dual_params=None):
        from acrl_sim.monitor import GraphMonitor

        self.env = graph_env(domain)
        self.logs = logs
        self.monitor = GraphMonitor(
            TaskConfig().region_names, domain_id=domain
        )  # lambda, pose, action, diagnostics
        self.commands = {
            "record": ("acrl_sim", "record", {"output": str(logs / "bag")}),
            "dual_updater_node": (
                "dual_updater",
                "dual_updater_node",
                {"wait_lambda_subscribers": 3, **(dual_params or {})},
            ),
            "policy_node": (
                "acrl_policy",
                "policy_node",
                {
                    "policy_file": str(policy_file),
                    "deterministic": True,
                    "wait_action_subscribers": 3,
                },
            ),
            "sim_node": (
                "acrl_sim",
                "sim_node",
                {
                    "max_steps": steps,
                    "seed": 1,
                    "wait_pose_subscribers": 3,
                    "wait_reward_subscribers": 3,
                    "wait_action_publishers": 1,
                    "resend_after": 0.5,
                },
            ),
        }
        self.procs = {}
        self.starts = dict.fromkeys(self.commands, 0)
        for name in self.commands:
            self.start(name)

    def start(self, name):
        pkg, exe, params = self.commands[name]
        self.starts[name] += 1
        log = self.logs / f"{name}.{self.starts[name]}.log"
        self.procs[name] = NodeProcess(pkg, exe, params, env=self.env, log_path=log)

    def kill(self, name):
        self.procs[name].proc.kill()  # SIGKILL: no clean-up of any kind
        self.procs[name].proc.wait()

    def recorded(self) -> int:
        return self.monitor.snapshot().diagnostics.get("recorder", {}).get("recorded_steps", 0)

    def finish(self, stall=120.0):
        """Wait for the sim to end its run, however slowly the graph goes (no new action for
        ``stall`` s fails), and the recorder to write all it got; close."""
        try:
            sim, seen, since = self.procs["sim_node"].proc, -1, time.monotonic()
            while sim.poll() is None:
                if (now := self.monitor.counts()["actions"]) != seen:
                    seen, since = now, time.monotonic()
                assert time.monotonic() - since < stall, (
                    f"no action after {seen}",
                    self.monitor.counts(),
                )
                time.sleep(0.5)
            assert sim.returncode == 0, self.procs["sim_node"].log_tail()
            last, stable = -1, 0
            while stable < 3:  # the recorder's count (1 Hz) unchanged for 3 s
                time.sleep(1.0)
                now = self.recorded()
                stable, last = (stable + 1 if now == last else 0), now
        finally:
            for p in self.procs.values():
                p.stop()
            self.monitor.close()

    def log(self, name, start=None) -> str:
        return (self.logs / f"{name}.{start or self.starts[name]}.log").read_text()


def runs_of(tr):
    """Per run of a bag: (states, actions, rewards, lambdas)."""
    return [
        tuple(x[tr.run == r] for x in (tr.states, tr.actions, tr.rewards, tr.lambdas))
        for r in range(tr.run[-1] + 1)
    ]


def check_run(policy, states, actions, rewards, lambdas):
    world = World(TASK)
    np.testing.assert_allclose(world.step(states[:-1], actions[:-1]), states[1:], 0, 1e-12)
    np.testing.assert_array_equal(rewards, world.constraint_rewards(states))
    np.testing.assert_allclose(lambdas, dual_trajectory(rewards, [0.4, 0.4]), 0, 1e-12)
    answers = policy.act(states, lambdas, np.random.default_rng(0), deterministic=True)
    np.testing.assert_allclose(answers, actions, 0, 1e-9)


@pytest.mark.parametrize("node", ["policy_node", "dual_updater_node", "sim_node"])
def test_finding_12_a_node_killed_and_restarted_resumes_exactly_or_starts_a_new_run(
    installed, random_expert, domain_id, tmp_path, node
):
    """Before: a restarted policy_node used lambda_{t-3} for every remaining step, a restarted
    dual_updater_node began again at lambda = 0 and replayed 1,000 old rewards (the run
    collapsed, lambda near 550), a restarted sim_node started a new run while the dual kept
    the old lambda; all with diagnostics "ok". Now, killed with SIGKILL past the graph's
    history (``STEP_WRITER_HISTORY`` steps) and started again with the same command: the
    policy and the dual updater resume exactly (every step once, lambda = Algorithm 2 over the
    whole run, each action the answer to (s_t, lambda_t)); the sim starts a new run, which the
    others tell from the old one by its identity (the old run ends, each run exact)."""
    kill_at = itf.STEP_WRITER_HISTORY + 300  # past the writers' history
    steps = kill_at + 1200
    g = Graph(random_expert, steps, domain_id, tmp_path)
    try:
        assert wait_until(lambda: g.monitor.counts()["actions"] >= kill_at, 120), g.monitor.counts()
        g.kill(node)
        time.sleep(1.0)  # the graph stalls: the sim re-sends the step, nobody answers
        g.start(node)
    finally:
        g.finish()
    tr = bag.read_bag(tmp_path / "bag", 2)
    policy = load_policy(random_expert, task=TASK)
    runs = runs_of(tr)
    if node == "sim_node":  # the killed sim's run ended; the restarted sim's run is whole
        assert len(runs) == 2 and kill_at <= len(runs[0][0]) < steps and len(runs[1][0]) == steps
        new_run = "new run" in g.log("dual_updater_node") and "ended after step" in g.log(
            "dual_updater_node"
        )
        assert new_run, g.log("dual_updater_node")
    else:
        assert len(runs) == 1 and tr.step.tolist() == list(range(steps))
    for r in runs:
        check_run(policy, *r)
    if node == "dual_updater_node":
        assert "resumed run" in g.log(node), g.log(node)


def test_finding_12_a_dual_updater_without_the_runs_state_stops_with_one_line(
    installed, random_expert, domain_id, tmp_path
):
    """Restarted past the graph's history (``STEP_WRITER_HISTORY`` steps) with no saved state,
    lambda cannot be known: the dual updater exits 1 with one line naming the run and the step."""
    kill_at = itf.STEP_WRITER_HISTORY + 300  # past the writers' history
    steps = kill_at + 1200
    g = Graph(random_expert, steps, domain_id, tmp_path, dual_params={"save_state": False})
    try:
        assert wait_until(lambda: g.monitor.counts()["actions"] >= kill_at, 120), g.monitor.counts()
        g.kill("dual_updater_node")
        g.start("dual_updater_node")
        assert g.procs["dual_updater_node"].wait(60) == 1
    finally:
        for p in g.procs.values():
            p.stop()
        g.monitor.close()
    errors = [line for line in g.log("dual_updater_node").splitlines() if "[ERROR]" in line]
    assert len(errors) == 1 and "joined run" in errors[0] and "at step" in errors[0], errors


def test_finding_5_a_run_flooded_with_bad_messages_records_as_the_same_run_unflooded(
    installed, random_expert, domain_id, tmp_path
):
    """Before: a flood of foreign messages on the graph's topics ended up in the bag, which was
    then refused (``steps are incomplete``); NaN actions stamped with the current step hid 176
    real actions from the recorder's de-duplication; the recorder lost 14-27 ``/clock`` ticks.
    Now the recorder checks what it writes as the nodes do, and keeps every /clock tick: the
    flooded run's bag equals, array for array, the bag of the same run without the flood."""
    steps, per_topic = 2000, 2000
    keep_all = itf.QoSProfile(
        history=itf.HistoryPolicy.KEEP_ALL,
        reliability=itf.ReliabilityPolicy.RELIABLE,
        durability=itf.DurabilityPolicy.TRANSIENT_LOCAL,
    )

    def flood_every_topic(monitor):
        node = monitor.node
        pubs = {
            t: node.create_publisher(itf.TOPIC_TYPES[t], t, keep_all)
            for t in (itf.POSE_TOPIC, itf.ACTION_TOPIC, itf.CONSTRAINT_REWARDS_TOPIC)
        }
        lam = node.create_publisher(itf.StepValues, itf.LAMBDA_TOPIC, keep_all)
        assert wait_until(lambda: monitor.run is not None, 30), "no lambda from the graph"
        period = 100_000_000
        bad = {
            itf.POSE_TOPIC: [
                itf.make_pose(math.nan, 1.0, itf.step_stamp(k, period)) for k in range(per_topic)
            ],
            # NaN actions stamped with every step, as the graph's answers are
            itf.ACTION_TOPIC: [
                itf.make_action(math.nan, 0.0, itf.step_stamp(k, period)) for k in range(per_topic)
            ],
            itf.CONSTRAINT_REWARDS_TOPIC: [
                itf.make_values([1.0], ["red"], monitor.run, k, PERIOD_NS) for k in range(per_topic)
            ],
        }

        # in the hook, as the graph runs on in its own processes: a refused write that was
        # lost in a thread would pass a lighter flood off as this one
        for k in range(per_topic):
            for t, p in pubs.items():
                publish_all(p, [bad[t][k]])
        publish_all(lam, bad_lambdas(monitor.run, per_topic))

    common = dict(seed=6, deterministic=True, timeout=600)
    clean = run_graph(
        random_expert, steps, domain_id=domain_id, record_bag=tmp_path / "clean", **common
    )
    flooded = run_graph(
        random_expert,
        steps,
        domain_id=domain_id,
        log_dir=tmp_path / "logs",
        record_bag=tmp_path / "flooded",
        monitor_hook=flood_every_topic,
        **common,
    )
    a, b = (bag.read_bag(tmp_path / name, 2) for name in ("clean", "flooded"))
    for field in ("states", "actions", "rewards", "lambdas", "run", "step"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    check_bag_offline(tmp_path / "flooded", random_expert, steps)
    from rosbags.rosbag2 import Reader

    for path in (tmp_path / "clean", tmp_path / "flooded"):
        with Reader(path) as r:
            assert {c.topic: c.msgcount for c in r.connections}["/clock"] == steps
    # without the graph's key, the flood is refused unread (unauthenticated)
    dropped = flooded.recording.diagnostics["recorder"]
    assert dropped["dropped_unauthenticated_pose"] >= 1, dropped
    assert dropped["dropped_unauthenticated_action"] >= 1, dropped
    # a node publishes its counters only once they change: no entry, nothing dropped
    assert not any(k.startswith("dropped") for k in clean.recording.diagnostics.get("recorder", {}))


def test_a_recorder_that_matches_late_is_served_every_step_and_every_tick(
    installed, random_expert, domain_id, tmp_path
):
    """A recorder started after the run ended (the sim still up) gets the whole run from the
    writers' histories, /clock included, and closes by itself. Before, /clock was volatile: a
    recorder whose /clock reader matched late, or whose last ticks were unacknowledged when
    the sim exited, missed ticks and never reached its step count (CI: "the recorder did not
    get all 400 steps", a graph otherwise complete)."""
    steps = 300
    env = graph_env(domain_id)
    logs = tmp_path / "logs"
    nodes = [
        NodeProcess(pkg, exe, params, env=env, log_path=logs / f"{exe}.log")
        for pkg, exe, params in (
            ("dual_updater", "dual_updater_node", {"wait_lambda_subscribers": 1}),
            (
                "acrl_policy",
                "policy_node",
                {"policy_file": str(random_expert), "deterministic": True},
            ),
            (
                "acrl_sim",
                "sim_node",
                {
                    "max_steps": steps,
                    "seed": 2,
                    "wait_pose_subscribers": 1,  # the policy
                    "exit_when_done": False,
                },
            ),
        )
    ]
    rec = None
    try:
        sim = nodes[-1]
        done = f"done after {steps} steps"
        assert wait_until(lambda: done in sim.log_tail(), 120, poll=0.1), sim.log_tail()
        rec = self_closing_recorder(tmp_path / "bag", steps, env, logs / "record.log")
        wait_closed(rec)
    finally:
        for p in [rec, *nodes]:
            if p is not None:
                p.stop()
    check_bag_offline(tmp_path / "bag", random_expert, steps)
    from rosbags.rosbag2 import Reader

    with Reader(tmp_path / "bag") as r:
        assert {c.topic: c.msgcount for c in r.connections}["/clock"] == steps


def recorded_run(policy_file, steps, out, domain_id, hook, **kw):
    """A deterministic lock-step run (seed 6) recorded into ``out``, ``hook`` on its monitor."""
    return run_graph(
        policy_file,
        steps,
        seed=6,
        deterministic=True,
        record_bag=out,
        domain_id=domain_id,
        monitor_hook=hook,
        **kw,
    )


def test_a_recorder_stopped_mid_run_loses_nothing_and_the_graph_waits_for_it(
    installed, random_expert, domain_id, tmp_path
):
    """Before: the step writers kept the last 1,000 samples, and dropped the oldest one a reader
    had not acknowledged (a recorder stopped for 12 s in a 4,000-step run recorded 1,083 steps;
    in CI, a recorder behind a flood lost 2 /clock ticks). Now they keep all: the recorder,
    stopped (SIGSTOP) until the graph cannot go on, gets every step once it is let go, and the
    graph waits for it at STEP_WRITER_HISTORY steps, saying so on the writers' diagnostics.

    The recorder's participant announces a lease of 600 s (its own copy of the graph's
    profile): under Fast DDS's default 20 s, a graph slower than 250 steps/s saw the stopped
    recorder's lease expire before the history filled, and its writers dropped it (the case of
    ``test_a_reader_that_leaves_mid_run_is_counted_and_the_graph_goes_on``)."""
    steps = itf.STEP_WRITER_HISTORY + 2000
    out = tmp_path / "bag"
    profile = tmp_path / "long_lease.xml"
    shipped = Path(share_file("acrl_sim", "config/fastdds_loopback.xml")).read_text()
    lease = "<discovery_config><leaseDuration><sec>600</sec></leaseDuration></discovery_config>"
    anchor = "<avoid_builtin_multicast>"
    assert anchor in shipped
    profile.write_text(shipped.replace(anchor, lease + anchor, 1))
    seen = {}

    def stop_the_recorder(monitor):
        assert wait_until(lambda: monitor.run is not None, 30), "no lambda from the graph"
        pid = int(subprocess.check_output(["pgrep", "-f", f"output:={out}"]).split()[0])
        os.kill(pid, signal.SIGSTOP)
        try:
            seen["at_stop"] = monitor.counts()["poses"]

            def waits() -> bool:  # half a history on, the same count over 3 s: the graph waits
                before = monitor.counts()["poses"]
                if before < seen["at_stop"] + itf.STEP_WRITER_HISTORY // 2:
                    return False
                time.sleep(3.0)
                return monitor.counts()["poses"] == before

            assert wait_until(waits, 300), ("the graph never waited", seen, monitor.counts())
            seen["waited_at"] = monitor.counts()["poses"]
        finally:
            os.kill(pid, signal.SIGCONT)

    run = recorded_run(
        random_expert,
        steps,
        out,
        domain_id,
        stop_the_recorder,
        timeout=900,
        recorder_env={"FASTRTPS_DEFAULT_PROFILES_FILE": str(profile)},
    )
    # the graph went on until the recorder was a full history behind, and no further
    assert seen["waited_at"] < steps, seen
    assert seen["waited_at"] - seen["at_stop"] <= itf.STEP_WRITER_HISTORY + 1, seen
    check_bag_offline(out, random_expert, steps)
    diag = run.recording.diagnostics  # which writer filled first varies
    waited = {n: {k: v for k, v in d.items() if k.startswith("waits_")} for n, d in diag.items()}
    assert sum(sum(w.values()) for w in waited.values()) >= 1, diag
    assert not any(k.startswith("readers_lost") for d in diag.values() for k in d), diag


def test_a_reader_that_leaves_mid_run_is_counted_and_the_graph_goes_on(
    installed, random_expert, domain_id, tmp_path
):
    """Before: the policy and the dual updater checked their readers before every message, so a
    reader that left mid-run stalled lock-step, silently, until it came back or for good: a
    recorder stopped with Ctrl-C, or one SIGSTOPped for longer than Fast DDS's 20-s lease
    (its writers then drop it: on a graph slower than 250 steps/s that came before their history
    filled). Now the count holds back only the first message; a reader lost later is counted
    once on each writer and the run goes on to its end."""
    steps = 3000
    out = tmp_path / "bag"
    seen = {}

    def interrupt_the_recorder(monitor):
        assert wait_until(lambda: monitor.counts()["poses"] >= 500, 120)
        pid = int(subprocess.check_output(["pgrep", "-f", f"output:={out}"]).split()[0])
        os.kill(pid, signal.SIGINT)
        seen["at_stop"] = monitor.counts()["actions"]

    run = recorded_run(random_expert, steps, out, domain_id, interrupt_the_recorder, timeout=600)
    a = run.recording.arrays()
    assert len(a["actions"]) == steps, run.recording.counts()
    diag = run.recording.diagnostics
    assert diag["policy_node"].get("readers_lost_action") == 1, diag["policy_node"]
    assert diag["dual_updater_node"].get("readers_lost_lambda") == 1, diag["dual_updater_node"]
    # Ctrl-C closed the bag, often mid-step: its read then names the step and the mend,
    # reindex, which keeps the complete steps
    try:
        bag.read_bag(out, 2)
    except bag.BagError as exc:
        assert "has no message for" in str(exc) and f"acrl_sim reindex {out}" in str(exc), exc
    from acrl_sim.bag_recover import reindex

    rep = reindex(out)
    tr = bag.read_bag(out, 2)
    assert len(tr) == rep["steps"] and 500 <= len(tr) <= seen["at_stop"] + 50, (len(tr), seen)
    np.testing.assert_array_equal(tr.states, a["poses"][: len(tr)])
    np.testing.assert_array_equal(tr.actions, a["actions"][: len(tr)])
    np.testing.assert_array_equal(tr.lambdas, a["lambdas"][: len(tr)])
