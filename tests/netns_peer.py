"""A peer on "another host" (run inside a network namespace by test_netns.py): it joins the
domain by naming the graph's host in ROS_STATIC_PEERS, listens to the step topics for
``seconds`` and offers a forged action writer, then prints what it got as one JSON line."""

import json
import sys
import time

import rclpy

from acrl_sim import interfaces as itf


def main() -> None:
    seconds = float(sys.argv[1])
    rclpy.init()
    node = rclpy.create_node("peer")
    got = {t: 0 for t in (itf.POSE_TOPIC, itf.CONSTRAINT_REWARDS_TOPIC, itf.LAMBDA_TOPIC)}
    types = {itf.POSE_TOPIC: itf.PoseStamped}
    for topic in got:
        node.create_subscription(
            types.get(topic, itf.StepValues),
            topic,
            lambda _msg, t=topic: got.__setitem__(t, got[t] + 1),
            itf.STEP_READER_QOS,
        )
    forged = node.create_publisher(itf.Vector3Stamped, itf.ACTION_TOPIC, itf.STEP_QOS)
    end, readers = time.monotonic() + seconds, 0
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
        readers = max(readers, forged.get_subscription_count())
    print(json.dumps({"received": got, "action_readers_matched": readers}), flush=True)


if __name__ == "__main__":
    main()
