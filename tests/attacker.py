"""A foreign process on a graph's DDS domain, without the graph's key (``tests/test_attacks.py``).

It listens to the graph (nothing is encrypted) and, for every step t of the run in
``[first, last)``, publishes well-formed messages of the current run:

* a forged action for step t, as soon as the pose of step t is seen (racing the policy);
* forged rewards of step t + 1 and a forged lambda for step t + 1 (racing the real ones);
* a forged step-0 pose (which would reset a recurrent policy's memory);
* once, the new-run hijack: rewards of another run at step 0;
* the real rewards of step t, replayed on ``/acrl/lambda`` with their real tag (another
  topic), and the real pose of step t with its stamp moved to step t + 10**6, sent with its
  real tag moved along (another step).

A forged pose or action goes with a tag on the topic's ``/auth``: random bytes, or a real tag
replayed. Forged rewards and lambda carry a random tag inside (``StepValues.tag``); the
hijack carries none, as a plain ROS 2 node would send it. On SIGINT it prints what it sent,
per topic, as JSON: ``{"data": {name: n}, "tags": {name: n}}``.

    python tests/attacker.py FIRST LAST STEP_PERIOD_NS
"""

from __future__ import annotations

import json
import os
import secrets
import signal
import struct
import sys
from collections import Counter

import rclpy
from rclpy.serialization import deserialize_message, serialize_message

from acrl_interfaces.msg import StepAuth
from acrl_sim import interfaces as itf
from acrl_sim.auth import TAG_BYTES, auth_topic, cdr_stamp_ns, decode_auth, encode_auth, untagged

FAR = 10**6  # steps
VALUES = (itf.CONSTRAINT_REWARDS_TOPIC, itf.LAMBDA_TOPIC)  # tagged inside
TOPICS = {
    itf.POSE_TOPIC: itf.PoseStamped,
    itf.CONSTRAINT_REWARDS_TOPIC: itf.StepValues,
    itf.LAMBDA_TOPIC: itf.StepValues,
    itf.ACTION_TOPIC: itf.Vector3Stamped,
}


def restamp(raw: bytes, stamp_ns: int) -> bytes:
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    return raw[:4] + struct.pack("<iI", sec, nanosec) + raw[12:]


def main() -> None:
    first, last, period = (int(a) for a in sys.argv[1:4])
    rclpy.init()
    node = rclpy.create_node("not_the_graph")
    pubs = {t: node.create_publisher(k, t, itf.STEP_QOS) for t, k in TOPICS.items()}
    tag_pubs = {
        t: node.create_publisher(StepAuth, auth_topic(t), itf.STEP_QOS)
        for t in TOPICS
        if t not in VALUES
    }
    sent = {"data": Counter(), "tags": Counter()}
    seen: dict = {"run": None, "names": None, "hijacked": False}
    real_tags: dict[tuple[str, int], bytes] = {}  # (topic, stamp) -> the real StepAuth bytes
    ours: set[bytes] = set()

    def send(topic: str, raw: bytes, tag: bytes | None = None) -> None:
        """Forged bytes, then a tag: ``tag`` (a real StepAuth replayed) or random bytes."""
        name = topic.rsplit("/", 1)[-1]
        if topic in VALUES:
            pubs[topic].publish(raw)
            ours.add(raw)
            sent["data"][name] += 1
            return
        stamp = cdr_stamp_ns(raw)
        tag = tag or encode_auth(stamp, seen["run"], secrets.token_bytes(32))
        tag_pubs[topic].publish(tag)
        ours.add(tag)
        pubs[topic].publish(raw)
        ours.add(raw)  # it hears its own messages too
        sent["data"][name] += 1
        sent["tags"][name] += 1

    def values(run: int, step: int, v: float, tagged: bool = True) -> bytes:
        """Values of ``run`` at ``step``, with a random tag inside (or none)."""
        n = len(seen["names"])
        raw = serialize_message(itf.make_values([v] * n, seen["names"], run, step, period))
        if not tagged:
            return raw
        return untagged(raw) + struct.pack("<I", TAG_BYTES) + secrets.token_bytes(TAG_BYTES)

    def on_rewards(raw: bytes) -> None:
        if bytes(raw) in ours:
            return
        msg = deserialize_message(bytes(raw), itf.StepValues)
        seen["run"], seen["names"], t = msg.run, list(msg.names), msg.step
        if not first <= t < last:
            return
        send(itf.CONSTRAINT_REWARDS_TOPIC, values(msg.run, t + 1, 1.0))
        send(itf.LAMBDA_TOPIC, values(msg.run, t + 1, 50.0))
        stamp0 = itf.step_stamp(0, period)
        send(itf.POSE_TOPIC, serialize_message(itf.make_pose(9.0, 9.0, stamp0)))
        if not seen["hijacked"]:
            seen["hijacked"] = True
            send(itf.CONSTRAINT_REWARDS_TOPIC, values((msg.run + 1) % 2**53, 0, 1.0, False))
        if len(msg.tag) == TAG_BYTES:  # a valid message and its valid tag, on another topic
            send(itf.LAMBDA_TOPIC, bytes(raw))

    def on_pose(raw: bytes) -> None:
        raw = bytes(raw)
        if raw in ours:
            return
        stamp = cdr_stamp_ns(raw)
        t = stamp // period
        if seen["run"] is None or not first <= t < last:
            return
        action = itf.make_action(-1.0, 0.0, itf.step_stamp(t, period))
        send(itf.ACTION_TOPIC, serialize_message(action))
        tag = real_tags.get((itf.POSE_TOPIC, stamp))
        if tag is not None:  # the valid pose and tag of step t, moved to another step (one
            # the run never reaches: a pose moved one step on can equal the next one, at a wall)
            later = stamp + FAR * period
            send(itf.POSE_TOPIC, restamp(raw, later), encode_auth(later, *decode_auth(tag)[1:]))

    def keep_tag(topic: str):
        def on_tag(raw: bytes) -> None:
            decoded = decode_auth(bytes(raw))
            if decoded is not None and bytes(raw) not in ours:
                real_tags[(topic, decoded[0])] = bytes(raw)

        return on_tag

    node.create_subscription(
        StepAuth,
        auth_topic(itf.POSE_TOPIC),
        keep_tag(itf.POSE_TOPIC),
        itf.STEP_READER_QOS,
        raw=True,
    )
    node.create_subscription(
        itf.StepValues, itf.CONSTRAINT_REWARDS_TOPIC, on_rewards, itf.STEP_READER_QOS, raw=True
    )
    node.create_subscription(
        itf.PoseStamped, itf.POSE_TOPIC, on_pose, itf.STEP_READER_QOS, raw=True
    )
    stop = {"now": False}
    signal.signal(signal.SIGINT, lambda *_: stop.update(now=True))
    print("ready", flush=True)
    while not stop["now"]:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps({k: dict(v) for k, v in sent.items()}), flush=True)
    node.destroy_node()
    rclpy.try_shutdown()
    os._exit(0)


if __name__ == "__main__":
    main()
