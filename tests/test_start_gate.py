"""The start gate (acrl_sim.start_gate): a sim holds step 0 until each follower hears every
writer it needs, so no reader matches its writer after the run began."""

import time

import rclpy
from rclpy.context import Context
from rclpy.node import Node

from acrl_sim import interfaces as itf
from acrl_sim.launch import NodeProcess, graph_env, wait_until
from acrl_sim.monitor import spin_in_background
from acrl_sim.start_gate import StartGate, unheard


def test_the_sim_holds_step_0_until_every_follower_hears_its_writers(
    installed, domain_id, tmp_path
):
    context = Context()
    rclpy.init(context=context, domain_id=domain_id)
    node = Node("follower", context=context)
    poses: list[int] = []
    pose_reader = node.create_subscription(
        itf.PoseStamped,
        itf.POSE_TOPIC,
        lambda msg: poses.append(itf.read_step(msg.header.stamp, round(0.1 * 1e9))),
        itf.STEP_READER_QOS,
    )
    lambda_reader = node.create_subscription(
        itf.StepValues, itf.LAMBDA_TOPIC, lambda _msg: None, itf.STEP_READER_QOS
    )
    gate = StartGate(node, {itf.POSE_TOPIC: pose_reader, itf.LAMBDA_TOPIC: lambda_reader})
    executor, thread = spin_in_background(context, node)
    log = tmp_path / "sim.log"
    sim = NodeProcess(
        "acrl_sim",
        "sim_node",
        {
            "max_steps": 3,
            "wait_pose_subscribers": 1,
            "wait_reward_subscribers": 0,
            "wait_action_publishers": 0,
            "wait_ready_subscribers": 1,
        },
        env=graph_env(domain_id),
        log_path=log,
    )
    try:
        # the sim is up and matched on the writers' side, but the follower hears no lambda
        # writer: it is not ready, and the sim sends no step
        assert wait_until(lambda: pose_reader.get_publisher_count() >= 1, 30)
        time.sleep(2.0)
        assert unheard(gate.readers) == [itf.LAMBDA_TOPIC]
        assert not gate.ready and poses == []
        assert "starting" not in log.read_text()
        # a lambda writer appears: the follower says it is ready, and step 0 comes
        node.create_publisher(itf.StepValues, itf.LAMBDA_TOPIC, itf.STEP_QOS)
        assert wait_until(lambda: poses, 30), sim.log_tail()
        assert gate.ready and poses[0] == 0
        assert "ready_subscribers': 1" in log.read_text()
    finally:
        sim.stop()
        context.try_shutdown()
        thread.join(timeout=2.0)
        node.destroy_node()
