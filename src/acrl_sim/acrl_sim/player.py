"""play: publish a bag's topics in their recorded order (ros2bag is not available here).

Messages go out raw, exactly as recorded, with the bag's ``/clock``; with the graph's key
(:mod:`acrl_sim.auth`) each goes out with a tag of this graph, for the run its values name.
Pacing:

* ``rate`` > 0: log-time gaps scaled by 1/rate (``rate:=1.0`` is real time at the sim's period);
* ``rate`` = 0: as fast as the subscribers take them: with ``lockstep:=true`` the player waits,
  after each pose, for the action answering it on ``/acrl/action`` (from a live policy_node,
  say) before the next step, so a policy can be replayed on recorded states step by step
  (record its answers with ``record``); without it, at most ``max_rate`` messages/s (the
  writers keep what a subscriber has not acknowledged, and wait for one 5000 behind; an
  acknowledgement is not a processed message).

``topics`` selects (default: all in the bag); ``remap`` renames, ``["/acrl/action:=/rec/action"]``.
Before the first message it waits until every published topic but ``/clock`` (which no acrl
node reads) has ``wait_subscribers``, and
until ``wait_ready_subscribers`` followers hear every writer (:mod:`acrl_sim.start_gate`).

    ros2run acrl_sim play --ros-args -p bag:=out/run1 -p topics:="['/acrl/pose','/acrl/lambda']"
"""

from __future__ import annotations

import sys
import time

from rclpy.duration import Duration
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader

from acrl_sim import interfaces as itf
from acrl_sim.bag.schema import SCHEMA, untagged_values, with_tag_field
from acrl_sim.node_base import AcrlNode, FatalNodeError, run_node
from acrl_sim.start_gate import ready_publisher


class Player(AcrlNode):
    def __init__(self) -> None:
        super().__init__("player")
        path = self.param("bag", "", "Bag folder to play. Required.")
        self.rate = self.param("rate", 0.0, "Speed factor; 0: as fast as subscribers take it.")
        self.lockstep = self.param("lockstep", False, "After each pose wait for its action.")
        topics = self.param("topics", [""], "Topics to play; empty: every topic of the bag.")
        remaps = self.param("remap", [""], "Renames, 'from:=to'.")
        self.wait_subscribers = self.param("wait_subscribers", 1, "Subscribers per topic.")
        self.wait_ready = self.param(
            "wait_ready_subscribers",
            0,
            "Followers that must say they hear every writer first (/acrl/ready, start_gate).",
        )
        self.timeout = self.param("action_timeout", 10.0, "Lockstep: seconds to wait.")
        self.max_rate = self.param(
            "max_rate", 10000.0, "rate 0 without lockstep: messages/s at most."
        )
        if not path:
            raise FatalNodeError("parameter bag is required")
        try:
            self.reader = Reader(path)
            self.reader.open()
        except Exception as exc:  # noqa: BLE001 - rosbags raises several kinds
            raise FatalNodeError(f"{path}: not a readable rosbag2 folder ({exc})") from None
        chosen = [t for t in topics if t] or [c.topic for c in self.reader.connections]
        rename = dict(r.split(":=", 1) for r in remaps if ":=" in r)
        self.conns = [c for c in self.reader.connections if c.topic in chosen]
        unknown = sorted(set(chosen) - {c.topic for c in self.conns})
        if unknown or not self.conns:
            raise FatalNodeError(f"{path}: topic(s) not in the bag: {', '.join(unknown)}")
        for c in self.conns:  # the nodes take the graph's types only
            want = SCHEMA.get(c.topic, (c.msgtype,))[0]
            if c.msgtype != want:
                raise FatalNodeError(
                    f"{path}: {c.topic} holds {c.msgtype}, the graph's nodes take {want} (a bag "
                    "from before acrl_interfaces: read_bag reads it, play does not send it)"
                )
        #: connections of StepValues as defined before the tag field: sent as the type is now
        self._untagged = {c.id for c in self.conns if untagged_values(c)}
        self.pubs = {}
        for c in self.conns:  # /clock included, untagged as the sim's (acrl_sim.auth)
            self.pubs[c.topic] = self.create_step_publisher(
                itf.TOPIC_TYPES[c.topic],
                rename.get(c.topic, c.topic),
                tagged=c.topic != itf.CLOCK_TOPIC,
            )
        self._ranks = dict.fromkeys(self.pubs, 0)  # the k-th message of a topic is step k
        self._waiting_for: bytes | None = None
        self._asked_stamp: bytes | None = None
        self._asked_step = -1
        self._end_after_answer = False
        self._run = 0  # the run of the values played last: poses and actions are tagged for it
        if self.lockstep:
            self.create_step_subscription(
                itf.Vector3Stamped, itf.ACTION_TOPIC, self._on_action, itf.STEP_QOS, raw=True
            )
        self.path = path
        self.ready_pub = ready_publisher(self)
        self.create_timer(0.05, self._start)
        self._started = False

    def _on_action(self, raw: bytes) -> None:
        if self._waiting_for is not None and bytes(raw[4:12]) == self._waiting_for:
            self._waiting_for = None
            self.count("answered")
            if self._end_after_answer:
                return self._finish()
            self._pump()

    def _start(self) -> None:
        if self._started:
            return
        read = [p for t, p in self.pubs.items() if t != itf.CLOCK_TOPIC]  # no acrl node reads it
        if any(p.get_subscription_count() < self.wait_subscribers for p in read):
            return
        if self.ready_pub.get_subscription_count() < self.wait_ready:
            return
        self._started = True
        self._messages = self.reader.messages(connections=self.conns)
        self._t0, self._first_log, self._n = time.monotonic(), None, 0
        self._pending = None
        self.create_timer(0.05 if self.lockstep else 0.001, self._pump)
        self._pump()

    def _pump(self) -> None:
        """Publish until a lock-step pose waits for its action, pacing is due, or the end."""
        if not self._started or self.done.done():
            return
        if self._waiting_for is not None:
            if time.monotonic() - self._asked > self.timeout:
                self.get_logger().error(f"no action answered a pose in {self.timeout} s: stop")
                self._finish(1)
            return
        while True:
            item = self._pending or self._next()
            self._pending = None
            if item is None:
                if self._asked_stamp is not None:  # the last step's answer
                    self._pending, self._waiting_for = None, self._asked_stamp
                    self._asked_stamp, self._asked = None, time.monotonic()
                    self._end_after_answer = True
                    return
                return self._finish()
            conn, t_log, raw, step = item
            if self._asked_stamp is not None and step > self._asked_step:
                # the whole step is out: wait for the action answering its pose
                self._pending, self._waiting_for = item, self._asked_stamp
                self._asked_stamp, self._asked = None, time.monotonic()
                return
            if self.rate > 0:
                self._first_log = t_log if self._first_log is None else self._first_log
                due = self._t0 + (t_log - self._first_log) * 1e-9 / self.rate
                if time.monotonic() < due:
                    self._pending = item
                    return
            if self.rate == 0 and not self.lockstep:
                due = self._t0 + self._n / self.max_rate  # subscribers queue 1000 at most
                if time.monotonic() < due:
                    self._pending = item
                    return
            pub = self.pubs[conn.topic]
            raw = with_tag_field(raw) if conn.id in self._untagged else bytes(raw)
            if pub.auth is not None and pub.is_values:  # the run the next tags name
                self._run = deserialize_message(raw, itf.StepValues).run
            pub.publish_raw(raw, self._run)
            self._n += 1
            if self.lockstep and conn.topic == itf.POSE_TOPIC:
                self._asked_stamp, self._asked_step = bytes(raw[4:12]), step

    def _next(self):
        """The next message with its step: its rank in its topic (log times may be anything,
        as in a bag of ``ros2 bag record``)."""
        item = next(self._messages, None)
        if item is None:
            return None
        conn, t_log, raw = item
        step = self._ranks[conn.topic]
        self._ranks[conn.topic] += 1
        return conn, t_log, raw, step

    def _finish(self, code: int = 0) -> None:
        for p in self.pubs.values():  # the last messages reach every subscriber
            p.wait_for_all_acked(Duration(seconds=5))
        self.count("published", self._n)
        self.get_logger().info(f"played {self._n} messages of {self.path}")
        self.reader.close()
        if not self.done.done():
            self.done.set_result(code)


def main(args: list[str] | None = None) -> None:
    sys.exit(run_node(Player, args))


if __name__ == "__main__":
    main()
