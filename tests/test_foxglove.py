"""foxglove_bridge: a Foxglove WebSocket client sees the graph's pose, action, lambda and time
fractions step by step, exactly as the monitor recorded them; the shipped layout is current."""

import json

import numpy as np
import pytest
from test_task_pipeline import random_task_policy

from acrl_sim.foxglove_client import FoxgloveClient, start_bridge
from acrl_sim.launch import NodeProcess, graph_env, wait_until
from acrl_sim.live_view import LiveView, layout_json
from acrl_sim.world import TaskConfig, World
from gail_trainer.pipeline.run_graph import run_graph

PERIOD_NS = 100_000_000  # the graph's default step_period

TASK = TaskConfig()
JSON_TOPICS = {"/acrl/pose", "/acrl/action", "/acrl/lambda", "/acrl/time_fraction"}
STEPS = 400


def runs(payloads: list[dict]) -> tuple[list[dict], list[dict]]:
    """The live run's payloads and the replay's, each step once: a lock-step re-send (the
    policy's answer to a re-sent pose; lambda_0 and lambda_1 again, the dual updater's answer to
    a re-sent step 0) is served as it was on the graph, and must repeat its step exactly. The
    replay starts at the first step 0 that follows a step past 1."""
    starts = [
        i for i, p in enumerate(payloads) if p["step"] == 0 and i and payloads[i - 1]["step"] > 1
    ]
    cut = starts[0] if starts else len(payloads)
    out = []
    for part in (payloads[:cut], payloads[cut:]):
        first: dict[int, dict] = {}
        for p in part:
            assert first.setdefault(p["step"], p) == p, f"step {p['step']}: {first[p['step']]}, {p}"
        out.append(list(first.values()))
    return out[0], out[1]


def subscribed(log_path, topics):
    text = log_path.read_text()
    return all(f"subscribed to {t}" in text for t in topics)


@pytest.mark.graph
def test_a_websocket_client_gets_every_step_as_the_monitor_recorded_it(
    installed, random_expert, domain_id, tmp_path
):
    env = graph_env(domain_id)
    log = tmp_path / "bridge.log"
    bridge, url = start_bridge(env, log, scene_rate_hz=20.0)
    try:
        with FoxgloveClient(url) as client:
            assert client.wait_for_channels(JSON_TOPICS | {"/acrl/scene"}, 10)
            assert wait_until(lambda: subscribed(log, JSON_TOPICS | {"/acrl/scene"}), 10)
            bag_path = tmp_path / "bag"
            run = run_graph(random_expert, STEPS, seed=3, domain_id=domain_id, record_bag=bag_path)

            rec = run.recording.arrays()  # what the monitor recorded, each step once
            steps = {t: STEPS for t in JSON_TOPICS} | {"/acrl/lambda": len(rec["lambdas"])}

            def complete(part: int):
                def check() -> bool:
                    return all(len(runs(client.json(t))[part]) >= steps[t] for t in JSON_TOPICS)

                return check

            def counts() -> dict:
                return {t: len(client.json(t)) for t in JSON_TOPICS}

            assert wait_until(complete(0), 30), counts()  # the whole live run, then the replay
            pose_log_times = [t for t, _ in client.raw("/acrl/pose")]
            scenes = client.raw("/acrl/scene")
            # the recorded bag replayed with play: the same run again, from step 0
            topics = "['/acrl/pose','/acrl/action','/acrl/lambda']"
            player = NodeProcess(
                "acrl_sim",
                "play",
                {"bag": str(bag_path), "topics": topics, "wait_subscribers": 1},
                env=env,
                log_path=tmp_path / "play.log",
            )
            assert player.wait(120) == 0, player.log_tail()

            assert wait_until(complete(1), 30), counts()
            served = {t: client.json(t) for t in JSON_TOPICS}
    finally:
        bridge.stop()
    got, again = {}, {}
    for t in JSON_TOPICS:  # the live run, then the same steps played from the bag
        got[t], again[t] = runs(served[t])
        assert again[t] == got[t], t  # payload for payload, step for step
    assert len(rec["poses"]) == STEPS and len(rec["lambdas"]) >= STEPS
    poses = got["/acrl/pose"]
    assert [p["step"] for p in poses] == list(range(STEPS))
    assert np.array_equal([[p["x"], p["y"]] for p in poses], rec["poses"])  # exact floats
    assert pose_log_times[:STEPS] == [k * 100_000_000 for k in range(STEPS)]  # the sim's clock
    actions = got["/acrl/action"]
    assert [a["step"] for a in actions] == list(range(STEPS))
    assert np.array_equal([[a["x"], a["y"]] for a in actions], rec["actions"])
    lam = got["/acrl/lambda"]  # lambda_0 .. lambda_STEPS: the steps the messages carry
    assert [m["step"] for m in lam] == list(range(len(rec["lambdas"])))
    assert np.array_equal([[m[n] for n in TASK.region_names] for m in lam], rec["lambdas"])
    assert rec["lambdas"][1:].max() > 0  # the check sees moving multipliers, not zeros only
    frac = got["/acrl/time_fraction"]
    inside = World(TASK).constraint_rewards(rec["poses"])
    expected = np.cumsum(inside, axis=0) / np.arange(1, STEPS + 1)[:, None]
    assert [f["from_step"] for f in frac] == [0] * STEPS
    assert np.allclose([[f[n] for n in TASK.region_names] for f in frac], expected, atol=1e-12)
    assert all(f["requirement"] == {"red": 0.4, "blue": 0.4} for f in frac)
    assert scenes and all(b"red" in p and b"blue" in p and b"map" in p for _, p in scenes)
    # the graph's own summary (from the monitor) agrees with the bridge's last time fraction
    last = frac[-1]
    assert [last[n] for n in TASK.region_names] == pytest.approx(run.summary["time_fraction"])


def test_live_view_counts_gaps_repeats_and_stale_poses_never_absorbs_them():
    view = LiveView(TASK, 100_000_000, path_length=3)
    view.on_pose(5, 2.5, 7.5)  # joined a run under way
    _, f = view.on_pose(6, 2.5, 7.5)
    assert f["from_step"] == 5 and f["red"] == 1.0
    assert view.on_pose(6, 9.0, 9.0) is None  # a re-send of step 6
    assert view.on_pose(4, 9.0, 9.0) is None  # older than the run on view
    _, f = view.on_pose(9, 9.0, 9.0)  # steps 7, 8 missing: the count restarts
    assert (f["from_step"], f["red"], f["blue"]) == (9, 0.0, 0.0)
    _, f = view.on_pose(0, 7.5, 2.5)  # a new run
    assert view.on_pose(0, 7.5, 2.5) is None  # its first pose re-sent
    assert (f["from_step"], f["blue"], f["met"]["blue"], f["met"]["red"]) == (0, 1.0, True, False)
    assert view.counters == {
        "run_starts": 1,
        "pose_gaps": 1,
        "repeated_poses": 2,
        "dropped_stale_poses": 1,
    }
    assert list(view.path) == [(7.5, 2.5)]
    assert view.on_lambda(0, [0.0, 0.3]) == {"step": 0, "red": 0.0, "blue": 0.3}


def test_shipped_layout_is_the_one_the_code_makes(installed):
    shipped = installed / "acrl_sim" / "share" / "acrl_sim" / "config" / "foxglove_layout.json"
    assert shipped.read_text() == layout_json(TASK)
    paths = [
        p["value"]
        for item in json.loads(shipped.read_text())["content"]["items"][1]["content"]["items"]
        for p in item["content"]["config"]["paths"]
    ]
    assert "/acrl/time_fraction.red" in paths and "/acrl/lambda.blue" in paths


@pytest.mark.graph
def test_bad_input_is_dropped_counted_and_the_bridge_keeps_serving(installed, domain_id, tmp_path):
    import math

    from acrl_sim import interfaces as itf
    from acrl_sim.monitor import GraphMonitor

    env = graph_env(domain_id)
    log = tmp_path / "bridge.log"
    bridge, url = start_bridge(env, log)
    monitor = GraphMonitor(TaskConfig().region_names, domain_id=domain_id)
    try:
        with FoxgloveClient(url) as client:
            assert client.wait_for_channels(JSON_TOPICS, 10)
            assert wait_until(lambda: subscribed(log, JSON_TOPICS), 10)
            node = monitor.node
            pose_pub = node.create_publisher(itf.PoseStamped, itf.POSE_TOPIC, itf.STEP_QOS)
            lam_pub = node.create_publisher(itf.StepValues, itf.LAMBDA_TOPIC, itf.STEP_QOS)
            assert wait_until(
                lambda: (
                    pose_pub.get_subscription_count() >= 2 and lam_pub.get_subscription_count() >= 2
                ),
                10,
            )
            nan_pose = itf.make_pose(0.0, 0.0, itf.step_stamp(0, 100_000_000))
            nan_pose.pose.position.x = math.nan
            pose_pub.publish(nan_pose)
            off_step = itf.make_pose(1.0, 1.0, itf.step_stamp(0, 100_000_000))
            off_step.header.stamp.nanosec = 50_000_000  # half a step: no step of 0.1 s
            pose_pub.publish(off_step)
            lam_pub.publish(
                itf.make_values([1.0, 2.0, 3.0], ["a", "b", "c"], 1, 0, PERIOD_NS)
            )  # 3 values
            for k in range(3):  # and the valid ones after them are served
                pose_pub.publish(itf.make_pose(2.5, 7.5, itf.step_stamp(k, 100_000_000)))

            def counted():
                d = monitor.snapshot().diagnostics.get("foxglove_bridge", {})
                return d.get("dropped_pose") == 2 and d.get("dropped_lambda") == 1

            assert wait_until(counted, 20), monitor.snapshot().diagnostics
            assert wait_until(lambda: len(client.json("/acrl/pose")) >= 3, 10)
            assert [p["step"] for p in client.json("/acrl/pose")] == [0, 1, 2]
            assert client.json("/acrl/lambda") == []
            assert bridge.poll() is None
    finally:
        monitor.close()
        bridge.stop(timeout=30.0)  # a clean shutdown, however busy the cores are
    text = log.read_text()  # a line for the first drop taken (then at most one a second)
    assert (
        "dropped lambda message: lambda: regions ['a', 'b', 'c'], the task's are ['red', 'blue']"
        in text
        or "dropped pose message: pose: non-finite position (nan, 0.0)" in text
    ), text
    assert "Exception" not in text and "Traceback" not in text  # and a clean shutdown
    assert bridge.proc.returncode == 0


def test_task_live_view_follows_a_run_as_the_offline_core_has_it():
    """The task view's payloads of an offline diff_drive run: its states, commands, lambda, and
    running averages equal to the run's own; the scene draws the top view."""
    from acrl_sim.task_live_view import TaskLiveView
    from acrl_sim.tasks.diff_drive import DiffDriveTask
    from gail_trainer.task_pipeline.evaluate import rollout

    task = DiffDriveTask()
    pol = random_task_policy(task)
    ro = rollout(pol, task, 1, 120, seed=3, keep_demo=True)
    view = TaskLiveView(task, round(task.step_period * 1e9), path_length=50)
    for t in range(120):
        s = view.on_state(t, ro.states[t, 0])
        named = zip(task.state_names, map(float, ro.states[t, 0]), strict=True)
        assert s == {"step": t, **dict(named)}
        assert view.on_command(t, ro.actions[t, 0])["v"] == float(ro.actions[t, 0, 0])
        assert view.on_lambda(t, ro.lambdas[t, 0].tolist())["dock"] == float(ro.lambdas[t, 0, 0])
        avg = view.on_rewards(t, ro.rewards[t, 0].tolist())
    assert avg["step"] == 119 and avg["from_step"] == 0
    for i, name in enumerate(task.constraint_names):
        assert avg[name] == pytest.approx(
            float(ro.rewards[:, 0, i].astype(float).mean()), abs=1e-12
        )
        assert avg["met"][name] == (avg[name] >= task.requirements[i])
    assert view.on_rewards(119, [1.0, 1.0]) is None  # a re-send counts once
    assert view.on_rewards(50, [1.0, 1.0]) is None  # an older step is dropped
    assert view.on_rewards(125, [1.0, 0.0])["from_step"] == 125  # a gap restarts the count
    assert view.counters == {
        "run_starts": 1,
        "reward_gaps": 1,
        "repeated_rewards": 1,
        "dropped_stale_rewards": 1,
    }
    scene = view.scene().encode()  # protobuf: the entities' ids are in it as text
    for eid in (b"bounds", b"route", b"disc/dock", b"disc/hazard 0", b"robot", b"odom"):
        assert eid in scene, eid
    assert len(view.path) == 50


def test_shipped_task_layout_is_the_one_the_code_makes(installed):
    from acrl_sim.task_live_view import layout
    from acrl_sim.tasks.diff_drive import DiffDriveTask

    share = installed / "acrl_sim" / "share" / "acrl_sim" / "config"
    text = (share / "foxglove_layout_diff_drive.json").read_text()
    assert text == json.dumps(json.loads(layout(DiffDriveTask()).to_json()), indent=2) + "\n"
    assert "/acrl/requirements.dock" in text and "/acrl/lambda.safe" in text


@pytest.mark.graph
def test_bridge_with_a_task_serves_the_diff_drive_graph_as_its_bag_has_it(
    installed, domain_id, tmp_path
):
    """``foxglove_bridge task:=diff_drive`` on a live graph over /odom and /cmd_vel: every
    step's state, command and lambda, and the running averages, equal to the recorded bag."""
    from acrl_policy.policy_file import save_policy
    from acrl_sim.task_recorder import read_task_bag
    from acrl_sim.tasks.diff_drive import DiffDriveTask
    from gail_trainer.task_pipeline.graph import run_task_graph

    task, steps = DiffDriveTask(), 150
    topics = {"/acrl/state", "/acrl/command", "/acrl/lambda", "/acrl/requirements"}
    log = tmp_path / "bridge.log"
    bridge, url = start_bridge(graph_env(domain_id), log, task="diff_drive", scene_rate_hz=20.0)
    try:
        with FoxgloveClient(url) as client:
            assert client.wait_for_channels(topics | {"/acrl/scene"}, 10)
            assert wait_until(lambda: subscribed(log, topics | {"/acrl/scene"}), 10)
            path = save_policy(random_task_policy(task, seed=2), tmp_path / "expert.json")
            run_task_graph(
                "diff_drive",
                path,
                steps,
                tmp_path / "bag",
                seed=5,
                domain_id=domain_id,
                extra_subscribers=2,  # the bridge's state and rewards readers
                extra_followers=1,  # the bridge hears every writer before step 0
            )
            run = read_task_bag(tmp_path / "bag", task, steps)

            def by_step(topic: str) -> dict[int, dict]:
                return {p["step"]: p for p in client.json(topic)}

            # The bridge takes its readers topic by topic, so one channel's last step says
            # nothing of another's: wait for each one's own.
            counts = {
                "/acrl/state": steps + 1,
                "/acrl/lambda": steps,
                "/acrl/command": steps,
                "/acrl/requirements": steps,
            }
            assert wait_until(lambda: all(len(by_step(t)) >= n for t, n in counts.items()), 30)
            states, lams = by_step("/acrl/state"), by_step("/acrl/lambda")
            for t in range(steps + 1):
                assert [states[t][n] for n in task.state_names] == run.states[t].tolist()
            for t in range(steps):
                assert [lams[t][n] for n in task.constraint_names] == run.lambdas[t].tolist()
            cmds = by_step("/acrl/command")
            assert [cmds[t]["v"] for t in range(steps)] == run.actions[:, 0].tolist()
            last = by_step("/acrl/requirements")[steps - 1]
            assert last["from_step"] == 0
            for i, name in enumerate(task.constraint_names):
                assert last[name] == pytest.approx(run.rewards[:, i].mean(), abs=1e-12)

            # a scene goes out on a wall-clock timer: the one after the states were taken
            # draws the robot (those before the run have none)
            def scenes() -> list[bytes]:
                return [p for _, p in client.raw("/acrl/scene")]

            assert wait_until(lambda: scenes() and b"robot" in scenes()[-1], 10)
            assert all(b"disc/dock" in p for p in scenes())
    finally:
        bridge.stop()
    assert "dropped" not in log.read_text()


def test_a_non_loopback_host_is_refused_unless_public(installed, random_expert, tmp_path):
    """The stream has no authentication: the bridge and run_graph refuse a non-loopback host
    in one line unless told it is public; nothing starts."""
    import subprocess
    import sys

    log = tmp_path / "bridge.log"
    bridge = NodeProcess("acrl_sim", "foxglove_bridge", {"host": "0.0.0.0"}, log_path=log)
    assert wait_until(lambda: bridge.poll() is not None, 30)
    assert bridge.poll() == 2
    assert "is not a loopback address" in log.read_text() and "public:=true" in log.read_text()
    cmd = [
        sys.executable,
        "-m",
        "gail_trainer.pipeline.run_graph",
        "--policy",
        str(random_expert),
        "--steps",
        "10",
        "--foxglove",
        "0.0.0.0:8765",
    ]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and p.stderr.count("\n") == 1, p.stderr
    assert "--foxglove-public" in p.stderr
