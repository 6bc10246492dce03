"""Bags: record the live graph, read it back exactly, replay it, and generated demos."""

import json
import subprocess
import sys

import numpy as np
import pytest
from conftest import replay_into_policy_node, self_closing_recorder, wait_closed

from acrl_policy.policy_file import load_policy
from acrl_sim import bag, recorder
from acrl_sim.launch import find_executable, graph_env, ros_args, wait_until
from acrl_sim.world import TaskConfig
from dual_updater.dual import dual_trajectory
from gail_trainer.expert.generate_demos import generate_demos
from gail_trainer.pipeline.run_graph import run_graph

TASK = TaskConfig()


@pytest.fixture(scope="module")
def recorded(installed, random_expert, tmp_path_factory):
    d = tmp_path_factory.mktemp("rec")
    steps = 1200
    run = run_graph(
        random_expert, steps, seed=9, domain_id=201, log_dir=d / "logs", record_bag=d / "run1"
    )
    return d / "run1", run, steps


@pytest.mark.graph
def test_recorded_bag_equals_what_the_nodes_produced(recorded):
    path, run, steps = recorded
    tr = bag.read_bag(path, 2)
    a = run.recording.arrays()
    assert len(tr) == steps and tr.run.tolist() == [0] * steps
    assert tr.step.tolist() == list(range(steps))  # no gap, no duplicate
    np.testing.assert_array_equal(tr.states, a["poses"])
    np.testing.assert_array_equal(tr.actions, a["actions"])
    np.testing.assert_array_equal(tr.rewards, a["rewards"])
    np.testing.assert_array_equal(tr.lambdas, a["lambdas"][:steps])
    np.testing.assert_allclose(tr.lambdas, dual_trajectory(tr.rewards, [0.4, 0.4]), atol=1e-12)
    np.testing.assert_array_equal(tr.next_states[:-1], tr.states[1:])
    assert tr.done.tolist() == [False] * (steps - 1) + [True]
    assert tr.region_labels == ["red", "blue"]
    assert (path / "metadata.yaml").exists()


@pytest.mark.graph
def test_played_bag_arrives_in_order_and_equal(recorded, installed, tmp_path):
    path, _, steps = recorded
    env = graph_env(202)
    # the player may end before a recorder slowed by the load has written what it was sent
    # (CI: a recorder stopped as the player ended held 756 of 1,200 actions)
    rec = self_closing_recorder(tmp_path / "replay", steps, env, tmp_path / "rec.log")
    try:
        cmd = [
            str(find_executable("acrl_sim", "play")),
            # the recorder must hear every topic's writer too, or it may miss the first
            # messages (acrl_sim.start_gate)
            *ros_args({"bag": str(path), "wait_subscribers": 1, "wait_ready_subscribers": 1}),
        ]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        wait_closed(rec)
    finally:
        rec.stop()
    a, b = bag.read_bag(path, 2), bag.read_bag(tmp_path / "replay", 2)
    for field in ("states", "actions", "rewards", "lambdas", "step", "run"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)


def test_generated_demos_read_back_as_runs(random_expert, tmp_path):
    pol = load_policy(random_expert, 2)
    rep = generate_demos(pol, TASK, tmp_path / "demos", runs=7, steps=150, seed=3)
    tr = bag.read_bag(tmp_path / "demos", 2)
    assert rep["transitions"] == len(tr) == 7 * 150
    assert tr.run.max() == 6 and tr.done.sum() == 7
    assert np.array_equal(tr.step[:150], np.arange(150))
    for k in range(7):
        seg = slice(k * 150, (k + 1) * 150)
        np.testing.assert_allclose(
            tr.lambdas[seg], dual_trajectory(tr.rewards[seg], [0.4, 0.4]), atol=1e-12
        )
    with pytest.raises(FileExistsError):
        generate_demos(pol, TASK, tmp_path / "demos", runs=1, steps=1)


@pytest.mark.graph
def test_demo_generator_and_live_graph_make_the_same_trajectory(installed, random_expert, tmp_path):
    start = (3.3, 6.1)
    steps = 400
    run_graph(
        random_expert,
        steps,
        seed=0,
        deterministic=True,
        domain_id=203,
        start=start,
        record_bag=tmp_path / "live",
    )
    generate_demos(
        load_policy(random_expert, 2),
        TASK,
        tmp_path / "gen",
        runs=1,
        steps=steps,
        deterministic=True,
        starts=np.array([start]),
    )
    live, gen = bag.read_bag(tmp_path / "live", 2), bag.read_bag(tmp_path / "gen", 2)
    np.testing.assert_allclose(live.states, gen.states, atol=1e-9)
    np.testing.assert_allclose(live.actions, gen.actions, atol=1e-9)
    np.testing.assert_array_equal(live.rewards, gen.rewards)
    np.testing.assert_allclose(live.lambdas, gen.lambdas, atol=1e-9)


def test_bad_bags_give_one_line_errors(random_expert, tmp_path):
    with pytest.raises(bag.BagError, match="not a readable rosbag2 folder"):
        bag.read_bag(tmp_path / "nothing")
    generate_demos(load_policy(random_expert, 2), TASK, tmp_path / "ok", runs=2, steps=50)
    with pytest.raises(bag.BagError, match="the config has 3 regions"):
        bag.read_bag(tmp_path / "ok", 3)
    mcap = next((tmp_path / "ok").glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(bag.BagError) as exc:
        bag.read_bag(tmp_path / "ok", 2)
    assert "ok" in str(exc.value) and "\n" not in str(exc.value)


@pytest.mark.graph
def test_lockstep_replay_into_a_policy_node_reproduces_its_actions(
    installed, random_expert, tmp_path
):
    """Recorded (pose, lambda) replayed step by step into a policy node give the same actions."""

    steps = 300
    run_graph(
        random_expert,
        steps,
        seed=2,
        deterministic=True,
        domain_id=204,
        record_bag=tmp_path / "orig",
    )
    orig = bag.read_bag(tmp_path / "orig", 2)
    replayed = replay_into_policy_node(
        tmp_path / "orig", random_expert, 205, "['/acrl/pose','/acrl/lambda']", steps
    )
    assert replayed["action_steps"].tolist() == list(range(steps))
    np.testing.assert_allclose(replayed["actions"], orig.actions, atol=1e-12)
    # the same steps as ros2 bag record would have written them (wall-clock log times, another
    # order within a step, extra topics): the player steps by each topic's order, not log time
    from rosbags.rosbag2 import Reader

    raw = {t: [] for t in bag.SCHEMA}
    with Reader(tmp_path / "orig") as r:
        for conn, _, data in r.messages():
            raw[conn.topic].append(np.frombuffer(data, dtype=np.uint8))
    raw["lambda_T"] = raw[bag.LAMBDA_TOPIC][steps:]
    order = [bag.ACTION_TOPIC, bag.LAMBDA_TOPIC, bag.REWARDS_TOPIC, bag.POSE_TOPIC]
    write_like_ros2_bag_record(tmp_path / "foreign", "mcap", raw, steps, order)
    again = replay_into_policy_node(
        tmp_path / "foreign", random_expert, 205, "['/acrl/pose','/acrl/lambda']", steps
    )
    assert again["action_steps"].tolist() == list(range(steps))
    np.testing.assert_allclose(again["actions"], orig.actions, atol=1e-12)


@pytest.mark.graph
def test_sigkilled_recorder_bag_is_recovered_but_for_the_last_chunk(
    installed, random_expert, tmp_path
):
    from acrl_sim.bag_recover import reindex

    out = tmp_path / "killed"
    killed_at = {}

    def recorded(monitor) -> int:  # what the recorder says it has written (1 Hz, so <= it)
        return monitor.snapshot().diagnostics.get("recorder", {}).get("recorded_steps", 0)

    def kill_recorder_mid_run(monitor):
        assert wait_until(lambda: recorded(monitor) >= 3000, 120)
        rec_pid = int(subprocess.check_output(["pgrep", "-f", f"output:={out}"]).split()[0])
        killed_at["reported"] = recorded(monitor)
        subprocess.run(["kill", "-9", str(rec_pid)], check=True)
        killed_at["steps"] = monitor.counts()["actions"]

    run = run_graph(
        random_expert,
        5000,
        seed=6,
        domain_id=206,
        record_bag=out,
        monitor_hook=kill_recorder_mid_run,
    )
    with pytest.raises(bag.BagError, match="not a readable rosbag2 folder"):
        bag.read_bag(out, 2)
    rep = reindex(out)
    tr = bag.read_bag(out, 2)
    a = run.recording.arrays()
    n = len(tr)
    assert n == rep["steps"]
    # at most one chunk (1 MiB, about 1,400 steps of five messages) of what the recorder had
    # written is lost, however far behind the graph it was (finding 13: not the graph's count)
    assert killed_at["reported"] - 1500 <= n <= killed_at["steps"] + 50
    np.testing.assert_array_equal(tr.states, a["poses"][:n])
    np.testing.assert_array_equal(tr.actions, a["actions"][:n])
    np.testing.assert_array_equal(tr.lambdas, a["lambdas"][:n])
    assert (tmp_path / "killed.orig").is_dir()
    assert tr.custom_data["acrl.policy_kind"] == "expert"  # finding 4: the provenance is kept


def test_fast_mcap_reader_equals_the_message_by_message_decoder(
    random_expert, tmp_path, monkeypatch
):
    pol = load_policy(random_expert, 2)
    generate_demos(pol, TASK, tmp_path / "m", runs=30, steps=400, seed=5)  # several chunks
    generate_demos(pol, TASK, tmp_path / "s", runs=30, steps=400, seed=5, storage="sqlite3")
    slow = bag.read_bag(tmp_path / "s", 2)  # sqlite3: decoded message by message

    def no_slow_path(*_):
        raise AssertionError("the MCAP bag took the slow path")

    from acrl_sim.bag import read

    monkeypatch.setattr(read, "_read_slow", no_slow_path)
    fast = bag.read_bag(tmp_path / "m", 2)
    for field in ("states", "actions", "rewards", "lambdas", "run", "step", "done"):
        np.testing.assert_array_equal(getattr(fast, field), getattr(slow, field), err_msg=field)
    np.testing.assert_array_equal(fast.next_states[~fast.done], slow.next_states[~slow.done])
    from rosbags.rosbag2 import Reader

    with Reader(tmp_path / "m") as r:  # the bulk-written chunks are a valid bag for rosbags
        assert r.message_count == 5 * 30 * 400
        n = sum(1 for c, _, _ in r.messages() if c.topic == "/acrl/pose")
    assert n == 30 * 400


@pytest.mark.parametrize("normalize", [False, True])
def test_relabelled_replay_rewards_are_r_lambda_of_the_next_state(
    random_expert, tmp_path, normalize
):
    from stable_baselines3.common.buffers import ReplayBuffer

    from acrl_sim.envs import RegionsVecEnv
    from acrl_sim.world import World
    from gail_trainer.expert.relabel import fill_replay_buffer, relabel

    generate_demos(load_policy(random_expert, 2), TASK, tmp_path / "d", runs=4, steps=100)
    tr = bag.read_bag(tmp_path / "d", 2)
    data = relabel(tr, TASK, np.random.default_rng(0), normalize)
    assert len(data["obs"]) == len(tr) - 4  # the last step of each run has no s'
    world = World(TASK)
    keep = np.flatnonzero(~tr.done)
    r_next = world.constraint_rewards(tr.next_states[keep])  # r(s') from the positions alone
    lam = data["lambdas"]
    expected = (lam * (r_next - 0.4)).sum(axis=1)  # r_0 = 0 in the thesis task
    if normalize:
        expected = expected / (lam.sum(axis=1) + 0.1)
    np.testing.assert_allclose(data["rewards"], expected, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(data["obs"][:, 2:], lam / 10.0, rtol=1e-6)
    assert len(np.unique(lam[:, 0])) == len(lam)  # fresh lambda for every transition
    venv = RegionsVecEnv(8, TASK)
    buf = ReplayBuffer(1000, venv.observation_space, venv.action_space, n_envs=8)
    k = fill_replay_buffer(buf, data)
    assert k == len(data["obs"]) // 8 * 8 and buf.pos == k // 8
    np.testing.assert_array_equal(buf.rewards[: k // 8].reshape(-1), data["rewards"][:k])
    np.testing.assert_array_equal(buf.observations[: k // 8].reshape(-1, 4), data["obs"][:k])


@pytest.mark.graph
def test_recorder_keeps_the_clock(recorded):
    path, _, steps = recorded
    from rosbags.rosbag2 import Reader

    with Reader(path) as r:
        clock = [c for c in r.connections if c.topic == "/clock"][0]
        # every tick: the writer's history is as deep as the step topics', the reader keeps all
        assert clock.msgcount == steps


def encoded_steps(n: int, runs: int = 1, seed: int = 0, arrays: str = "typed"):
    """``n`` steps (``runs`` runs of n // runs steps) as StepEncoder messages, with their values
    (``arrays``: the form of the per-region values, see ``StepEncoder.ARRAY_FORMS``)."""
    task = TaskConfig()
    rng = np.random.default_rng(seed)
    states = rng.uniform(0, 10, (n, 2))
    angle = rng.uniform(0, 2 * np.pi, n)
    actions = np.stack([np.cos(angle), np.sin(angle)], axis=1)
    rewards = rng.integers(0, 2, (n, 2)).astype(float)
    lambdas = rng.uniform(0, 5, (n + 1, 2))  # lambda_T too
    steps_in_run = np.tile(np.arange(n // runs), runs)
    enc = bag.StepEncoder(task.region_names, arrays=arrays)
    msgs = enc.encode(steps_in_run, states, actions, rewards, lambdas[:n])
    # lambda_T: the multiplier after the last run's last step, of that run
    last = dict(runs=np.array([runs - 1]))
    msgs["lambda_T"] = enc.encode(
        np.array([n // runs]), states[:1], actions[:1], rewards[:1], lambdas[n:], **last
    )[bag.LAMBDA_TOPIC]
    return msgs, {"states": states, "actions": actions, "rewards": rewards, "lambdas": lambdas}


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_finding_1_every_row_is_filled_from_the_step_its_message_carries(tmp_path, storage):
    """Before: on sqlite3 the reader skipped a late-logged action and left actions[-1] as
    uninitialised memory. Now every message is placed by the step it carries, and every row is
    filled or the read fails naming the topic and the step: a message logged late, or two
    logged in swapped order, read at their places; a missing one, or two different ones of
    the same step, fail."""
    n = 20
    msgs, v = encoded_steps(n)

    def write(path, action_step, actions=None):
        actions = list(range(n)) if actions is None else actions
        with bag.BagWriter(path, storage) as w:
            for i in range(n):
                for topic in (bag.REWARDS_TOPIC, bag.POSE_TOPIC, bag.CLOCK_TOPIC, bag.LAMBDA_TOPIC):
                    w.write(topic, i, msgs[topic][i].data)
            for i in actions:
                w.write(bag.ACTION_TOPIC, action_step(i), msgs[bag.ACTION_TOPIC][i].data)

    write(tmp_path / "late", lambda i: i + 1 if i == n - 1 else i)
    np.testing.assert_array_equal(bag.read_bag(tmp_path / "late", 2).actions, v["actions"])
    write(tmp_path / "swapped", lambda i: {7: 8, 8: 7}.get(i, i))
    np.testing.assert_array_equal(bag.read_bag(tmp_path / "swapped", 2).actions, v["actions"])
    write(tmp_path / "lost", lambda i: i, [i for i in range(n) if i != 12])
    with pytest.raises(bag.BagError, match=r"lost: /acrl/action has no message for step 12"):
        bag.read_bag(tmp_path / "lost", 2)
    other = dict(msgs)
    other[bag.ACTION_TOPIC] = msgs[bag.ACTION_TOPIC].copy()
    # a second action of step 5, another one
    five = bag.StepEncoder(TASK.region_names).encode(
        np.array([5]), v["states"][:1], v["actions"][13:14], v["rewards"][:1], v["lambdas"][:1]
    )
    other[bag.ACTION_TOPIC][13] = five[bag.ACTION_TOPIC][0]
    with bag.BagWriter(tmp_path / "twice", storage) as w:
        w.write_steps(other, 0)
    with pytest.raises(bag.BagError, match=r"/acrl/action has two messages of step 5 .* differ"):
        bag.read_bag(tmp_path / "twice", 2)


@pytest.mark.parametrize("codec", ["none", "lz4"])
def test_a_bag_written_behind_is_the_bytes_of_one_written_in_turn(tmp_path, codec):
    """The write-behind thread (the demo generator's) writes the very bytes the caller's own
    writes would: every chunk, index and summary, in order, over several batches."""
    msgs, v = encoded_steps(6000, runs=3)
    msgs.pop("lambda_T")
    for behind in (False, True):  # the same folder name: the bag's metadata holds it
        with bag.BagWriter(
            tmp_path / str(behind) / "b", compression=codec, write_behind=behind
        ) as w:
            for k in range(3):
                w.write_steps({t: m[k * 2000 : (k + 1) * 2000] for t, m in msgs.items()}, k * 2000)
    a, b = (next((tmp_path / str(x) / "b").glob("*.mcap")).read_bytes() for x in (False, True))
    assert len(a) > 2**20 and a == b
    np.testing.assert_array_equal(bag.read_bag(tmp_path / "True" / "b", 2).states, v["states"])


def test_a_failed_write_behind_is_one_line_naming_the_file(tmp_path):
    """A write the kernel refuses (here /dev/full: no space left) is raised by the next write
    and by close, in one line naming the bag, and close still closes the file."""
    from acrl_sim.bag.write import WriteBehind

    f = open("/dev/full", "wb", buffering=0)  # noqa: SIM115 - WriteBehind owns and closes it
    wb = WriteBehind(f, tmp_path / "full")
    wb.write(np.zeros(2**20, dtype=np.uint8))
    assert wb.tell() == 2**20
    with wb.cond:  # the thread has tried it
        wb.cond.wait_for(lambda: not wb.items)
    with pytest.raises(bag.BagError, match=r"full: writing the bag failed \(No space left on"):
        wb.write(b"x" * 100)
    with pytest.raises(bag.BagError, match=r"full: writing the bag failed \(No space left on"):
        wb.close()
    assert f.closed
    # the same inside a BagWriter: write_steps raises it, and close ends the thread and file
    # though rosbags' own close stops at the failed write
    msgs, _ = encoded_steps(6000, runs=3)
    msgs.pop("lambda_T")
    w = bag.BagWriter(tmp_path / "b", write_behind=True, compression="none")
    w.behind.f.close()
    w.behind.f = open("/dev/full", "wb")  # noqa: SIM115 - the writer closes it
    with pytest.raises(bag.BagError, match=r"b: writing the bag failed \(No space left on"), w:
        for k in range(3):
            w.write_steps({t: m[k * 2000 : (k + 1) * 2000] for t, m in msgs.items()}, k * 2000)
            with w.behind.cond:
                w.behind.cond.wait_for(lambda: not w.behind.items)
    assert w.behind.f.closed and not w.behind.thread.is_alive()


def write_like_ros2_bag_record(
    path, storage, msgs, n, order, same_instant=False, array_type=bag.SCHEMA[bag.LAMBDA_TOPIC][0]
):
    """A bag as ``ros2 bag record`` writes one: wall-clock receive times as log times, the
    messages of a step in ``order``, extra topics (/rosout, /tf) and other offered QoS; the
    per-region values as ``array_type``."""
    from rosbags.rosbag2 import Writer

    t = bag.TYPESTORE.types
    types = {k: v[0] for k, v in bag.SCHEMA.items()}
    types[bag.REWARDS_TOPIC] = types[bag.LAMBDA_TOPIC] = array_type
    types["/rosout"], types["/tf"] = "rcl_interfaces/msg/Log", "tf2_msgs/msg/TFMessage"
    from rosbags import interfaces as ri

    inf = ri.QosTime(0x7FFFFFFF, 0xFFFFFFFF)  # ros2 bag record's offer: keep-last 10, volatile
    qos = ri.Qos(
        ri.QosHistory.KEEP_LAST,
        10,
        ri.QosReliability.RELIABLE,
        ri.QosDurability.VOLATILE,
        inf,
        inf,
        ri.QosLiveliness.AUTOMATIC,
        inf,
        False,
    )
    with Writer(path, version=9, storage_plugin=bag.STORAGES[storage]) as w:
        conns = {
            topic: w.add_connection(
                topic, msgtype, typestore=bag.TYPESTORE, offered_qos_profiles=[qos]
            )
            for topic, msgtype in types.items()
        }
        log = bag.TYPESTORE.serialize_cdr(
            t["rcl_interfaces/msg/Log"](
                stamp=t["builtin_interfaces/msg/Time"](sec=0, nanosec=0),
                level=20,
                name="sim_node",
                msg="step",
                file="sim_node.py",
                function="advance",
                line=1,
            ),
            "rcl_interfaces/msg/Log",
        )
        tf = bag.TYPESTORE.serialize_cdr(t["tf2_msgs/msg/TFMessage"](transforms=[]), types["/tf"])
        now = 1_765_000_000_123_456_789  # wall clock, ns
        rng = np.random.default_rng(1)
        for i in range(n):
            for j, topic in enumerate(order):
                now += 0 if same_instant else int(rng.integers(1, 3_000_000))
                w.write(conns[topic], now, msgs[topic][i].data)
                if j == 1:
                    w.write(conns["/rosout"], now, log)
                    w.write(conns["/tf"], now, tf)
        for last in msgs.get("lambda_T", []):
            w.write(conns[bag.LAMBDA_TOPIC], now + 1, last.data)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
@pytest.mark.parametrize("same_instant", [False, True])
def test_finding_2_a_bag_recorded_by_ros2_bag_record_reads_back_exactly(
    tmp_path, storage, same_instant
):
    """Wall-clock log times, a step's messages in another order (or all at one instant), extra
    topics and other QoS: the steps come from what the messages carry (the stamps, each topic's
    order), and the transitions are exactly the ones recorded, runs included."""
    n = 60
    msgs, v = encoded_steps(n, runs=3, seed=2)
    order = [bag.ACTION_TOPIC, bag.CLOCK_TOPIC, bag.POSE_TOPIC, bag.LAMBDA_TOPIC, bag.REWARDS_TOPIC]
    path = tmp_path / "recorded"
    write_like_ros2_bag_record(path, storage, msgs, n, order, same_instant)
    tr = bag.read_bag(path, 2)
    np.testing.assert_array_equal(tr.states, v["states"])
    np.testing.assert_array_equal(tr.actions, v["actions"])
    np.testing.assert_array_equal(tr.rewards, v["rewards"])
    np.testing.assert_array_equal(tr.lambdas, v["lambdas"][:n])
    assert np.array_equal(tr.step, np.tile(np.arange(20), 3)) and tr.done.sum() == 3


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
@pytest.mark.parametrize("arrays", ["header", "bare"])
def test_bags_from_before_acrl_interfaces_read_as_the_typed_bag_of_the_same_steps(
    tmp_path, storage, arrays
):
    """Bags written before the per-region values were typed hold std_msgs/Float64MultiArray:
    ``[run, step, values]`` (``data_offset`` 2) or, older, the values alone (0). Each reads
    exactly as the typed bag of the same steps, on the fast MCAP path and message by message
    (sqlite3), runs and lambda_T included."""
    n = 60
    order = [bag.REWARDS_TOPIC, bag.POSE_TOPIC, bag.CLOCK_TOPIC, bag.LAMBDA_TOPIC, bag.ACTION_TOPIC]
    typed, v = encoded_steps(n, runs=3, seed=2)
    old, _ = encoded_steps(n, runs=3, seed=2, arrays=arrays)
    write_like_ros2_bag_record(tmp_path / "typed", storage, typed, n, order)
    write_like_ros2_bag_record(
        tmp_path / "old", storage, old, n, order, array_type="std_msgs/msg/Float64MultiArray"
    )
    new, before = (bag.read_bag(tmp_path / name, 2) for name in ("typed", "old"))
    for name in ("states", "actions", "rewards", "lambdas", "run", "step", "done"):
        np.testing.assert_array_equal(getattr(before, name), getattr(new, name), err_msg=name)
    np.testing.assert_array_equal(new.lambdas, v["lambdas"][:n])
    assert before.region_labels == new.region_labels == TASK.region_names


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_bags_from_before_step_values_carried_a_tag_read_as_today_and_play_as_today(
    tmp_path, storage
):
    """A bag written before StepValues had its ``tag`` field stores that definition: it reads
    exactly as today's bag of the same steps (on the fast MCAP path and message by message),
    and its values are sent as today's type (an empty tag appended). Values unlike their
    stored definition fail the read in one line."""
    from rosbags.rosbag2 import Writer

    from acrl_sim.bag.schema import untagged_typestore, untagged_values, with_tag_field

    n, old_store = 60, untagged_typestore()
    task = TaskConfig()
    msgs, v = encoded_steps(n, runs=3, seed=4)
    steps_in_run = np.tile(np.arange(n // 3), 3)
    args = (steps_in_run, v["states"], v["actions"], v["rewards"], v["lambdas"][:n])
    old = bag.StepEncoder(task.region_names, typestore=old_store).encode(*args)
    assert old[bag.LAMBDA_TOPIC].shape[1] == msgs[bag.LAMBDA_TOPIC].shape[1] - 4

    def write(path, stores):
        with Writer(path, version=9, storage_plugin=bag.STORAGES[storage]) as w:
            conns = {
                t: w.add_connection(t, k[0], typestore=stores.get(t, bag.TYPESTORE))
                for t, k in bag.SCHEMA.items()
            }
            for i in range(n):
                for t in bag.SCHEMA:
                    m = old if t in stores else msgs
                    w.write(conns[t], bag.log_time(i, t), m[t][i].tobytes())

    values = (bag.REWARDS_TOPIC, bag.LAMBDA_TOPIC)
    write(tmp_path / "new", {})
    write(tmp_path / "old", dict.fromkeys(values, old_store))
    new, before = (bag.read_bag(tmp_path / name, 2) for name in ("new", "old"))
    for name in ("states", "actions", "rewards", "lambdas", "run", "step", "done"):
        np.testing.assert_array_equal(getattr(before, name), getattr(new, name), err_msg=name)
    np.testing.assert_array_equal(before.lambdas, v["lambdas"][:n])
    from rosbags.rosbag2 import Reader

    with Reader(tmp_path / "old") as r:  # what the player sends: today's bytes
        conns = [c for c in r.connections if c.topic in values]
        assert all(untagged_values(c) for c in conns)
        sent = [with_tag_field(raw) for _, _, raw in r.messages(connections=conns)]
    assert sorted(sent) == sorted(bytes(m) for t in values for m in msgs[t])
    # values unlike the definition stored for them (a writer keeps one schema per type)
    write(tmp_path / "mixed", {bag.LAMBDA_TOPIC: old_store})
    with pytest.raises(bag.BagError, match="mixed: corrupt bag .*StepValues"):
        bag.read_bag(tmp_path / "mixed", 2)


def test_a_bag_decodes_with_rosbags_alone_from_the_definitions_it_stores(tmp_path):
    """The MCAP bag stores acrl_interfaces' definitions: rosbags alone decodes its values, in a
    process where acrl_interfaces cannot be imported (no ROS environment)."""
    n = 6
    msgs, v = encoded_steps(n)
    with bag.BagWriter(tmp_path / "b", "mcap") as w:
        w.write_steps(msgs, 0)
    script = """
import json, sys
from pathlib import Path
try:
    import acrl_interfaces  # noqa: F401
    sys.exit("acrl_interfaces is importable here")
except ImportError:
    pass
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore
out = []
with AnyReader([Path(sys.argv[1])], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
    conns = [c for c in r.connections if c.topic == "/acrl/lambda"]
    for c, _, raw in r.messages(conns):
        m = r.deserialize(raw, c.msgtype)
        stamp = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
        out.append([c.msgtype, m.run, m.step, list(m.names), [float(x) for x in m.values], stamp])
print(json.dumps(out))
"""
    env = {"PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    done = subprocess.run(
        [sys.executable, "-c", script, str(tmp_path / "b")], env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    got = json.loads(done.stdout)
    assert [g[0] for g in got] == ["acrl_interfaces/msg/StepValues"] * n
    assert [g[1:3] for g in got] == [[0, k] for k in range(n)]
    assert all(g[3] == TASK.region_names for g in got)
    np.testing.assert_array_equal([g[4] for g in got], v["lambdas"][:n])
    assert [g[5] for g in got] == [k * bag.DEFAULT_STEP_PERIOD_NS for k in range(n)]


@pytest.mark.graph
def test_finding_4_a_recording_names_its_policy_and_task(
    recorded, random_expert, random_distilled, tmp_path
):
    """Before: the recorder wrote no custom_data, so load_demos took a recording of the
    distilled policy as expert demonstrations."""
    import json

    from gail_trainer.distill.demos import DemoError, load_demos

    path, _, _ = recorded  # the random expert's run
    custom = bag.read_bag(path, 2).custom_data
    assert custom["acrl.policy_kind"] == "expert"
    assert json.loads(custom["acrl.task"]) == TASK.to_dict()
    assert custom["acrl.policy_sha256"] == load_policy(random_expert, 2).sha256
    load_demos([str(path)], TASK)  # an expert recording is accepted
    distilled_bag = tmp_path / "graph_distilled"
    run_graph(random_distilled, 300, seed=1, domain_id=203, record_bag=distilled_bag)
    custom = bag.read_bag(distilled_bag, 2).custom_data
    assert custom["acrl.policy_kind"] == "distilled"
    assert custom["acrl.policy_sha256"] == load_policy(random_distilled, 2).sha256
    with pytest.raises(DemoError, match="recorded from a distilled policy"):
        load_demos([str(distilled_bag)], TASK)


def test_finding_4_reindex_keeps_the_provenance(random_expert, tmp_path):
    from acrl_sim.bag_recover import reindex

    path = tmp_path / "demos"
    generate_demos(load_policy(random_expert, 2), TASK, path, 5, 100, seed=0)
    before = bag.read_bag(path, 2)
    reindex(path)
    after = bag.read_bag(path, 2)
    assert after.custom_data == before.custom_data
    assert after.custom_data["acrl.policy_kind"] == "expert"
    np.testing.assert_array_equal(after.states, before.states)


def test_finding_3_chunk_crcs_are_written_and_a_flipped_byte_fails_the_read(
    random_expert, tmp_path
):
    """Every MCAP chunk carries the CRC-32 of its records. One flipped byte inside a chunk fails
    the read with one line naming the chunk (the fast reader, and reindex alike); a chunk whose
    CRC is 0 (not computed, as older writers leave it) still reads."""
    import struct
    import zlib

    from rosbags.rosbag2 import Reader

    from acrl_sim.bag_recover import reindex

    pol = load_policy(random_expert, 2)
    generate_demos(pol, TASK, tmp_path / "d", runs=30, steps=200, seed=1, compression="none")
    good = bag.read_bag(tmp_path / "d", 2)
    mcap = next((tmp_path / "d").glob("*.mcap"))
    with Reader(tmp_path / "d") as r:
        chunks = [(c.chunk_start_offset, c.chunk_length) for c in r.storage.storages[0].chunks]
    data = bytearray(mcap.read_bytes())
    assert len(chunks) >= 3
    for start, length in chunks:
        crc = struct.unpack_from("<I", data, start + 33)[0]
        comp = struct.unpack_from("<I", data, start + 37)[0]
        records = data[start + 41 + comp + 8 : start + length]
        assert crc != 0 and crc == zlib.crc32(records)
    original = bytes(data)
    for start, _ in chunks:  # CRC 0: not computed, nothing to check
        data[start + 33 : start + 37] = bytes(4)
    mcap.write_bytes(bytes(data))
    np.testing.assert_array_equal(bag.read_bag(tmp_path / "d", 2).lambdas, good.lambdas)
    start, length = chunks[2]
    data = bytearray(original)
    data[start + length // 2] ^= 0x80
    mcap.write_bytes(bytes(data))
    with pytest.raises(bag.BagError, match=f"chunk at byte {start} fails its CRC") as err:
        bag.read_bag(tmp_path / "d", 2)
    assert "\n" not in str(err.value)
    (tmp_path / "d" / "metadata.yaml").unlink()  # as a killed recorder leaves it
    with pytest.raises(bag.BagError, match=f"chunk at byte {start} fails its CRC"):
        reindex(tmp_path / "d")
    assert mcap.read_bytes() == bytes(data) and not (tmp_path / "d.orig").exists()  # untouched


def _place(events):
    """Feed an ActionPlacer poses ("p", step) and actions ("a", step, tag) in the order the
    recorder takes them; what it wrote (bag row -> tag) and counted."""
    placer = recorder.ActionPlacer()
    last_pose, rows, counts = None, {}, {}

    def take(placed):
        for p in placed:
            counts[p.what] = counts.get(p.what, 0) + 1
            if p.what in ("write", "gap"):
                assert p.index not in rows, f"row {p.index} written twice"
                rows[p.index] = p.raw.decode()

    for kind, step, *tag in events:
        if kind == "p":
            new_run = last_pose is None or (step == 0 and last_pose != 0)
            last_pose = step
            take(placer.pose(step, new_run))
        else:
            take(placer.action(step, tag[0].encode()))
    take(placer.end())
    return rows, counts


def test_finding_13_an_action_taken_before_the_pose_it_answers_goes_to_that_pose():
    """Before: the recorder took a restarted sim's first answer (action of step 0) before that
    run's pose 0, counted it and the next 1,301 as repeats of the old run's, and wrote the rest
    as the old run's (CI, test_finding_12 [sim_node]). Now an action waits for its pose."""
    old = [e for k in range(3) for e in (("p", k), ("a", k, f"A{k}"))]
    # the sim killed in step 3: its pose reached the policy, not the recorder
    new = [("a", 3, "A3"), ("a", 0, "B0"), ("p", 0), ("a", 1, "B1"), ("p", 1), ("p", 2)]
    rows, counts = _place([*old, *new, ("a", 2, "B2")])
    assert rows == {0: "A0", 1: "A1", 2: "A2", 3: "B0", 4: "B1", 5: "B2"}
    assert counts == {"write": 6, "unanswered": 1}
    # the killed step's pose reached the recorder after the new run's first answer
    rows, counts = _place([*old, ("a", 0, "B0"), ("p", 3), ("p", 0), ("a", 1, "B1"), ("p", 1)])
    assert rows == {0: "A0", 1: "A1", 2: "A2", 4: "B0", 5: "B1"}, "pose 3 has no answer"


def test_a_repeated_first_answer_waits_and_is_counted_once_the_run_goes_on():
    # a lock-step re-send of step 0, then the answer to pose 1 before pose 1
    events = [("p", 0), ("a", 0, "A0"), ("a", 0, "A0"), ("a", 1, "A1"), ("p", 1), ("p", 2)]
    rows, counts = _place([*events, ("a", 2, "A2")])
    assert rows == {0: "A0", 1: "A1", 2: "A2"} and counts == {"write": 3, "repeated": 1}
    # a restarted policy answers the sim's history again, from step 0
    run = [e for k in range(5) for e in (("p", k), ("a", k, f"A{k}"))]
    again = [("a", k, f"R{k}") for k in range(5)]
    rows, counts = _place([*run, ("p", 5), *again, ("a", 5, "A5"), ("p", 6), ("a", 6, "A6")])
    assert rows == {k: f"A{k}" for k in range(7)} and counts == {"write": 7, "repeated": 5}
    # the recording ends while a repeat of step 0 waits: the steps behind it are written
    rows, counts = _place([("p", 0), ("a", 0, "A0"), ("p", 1), ("a", 0, "A0"), ("a", 1, "A1")])
    assert rows == {0: "A0", 1: "A1"} and counts == {"write": 2, "repeated": 1}
