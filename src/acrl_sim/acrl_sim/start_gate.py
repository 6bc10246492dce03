"""The start gate: a sim's step 0 waits until every follower of the run can hear its writers.

DDS matches a writer and a reader on each side separately. The sims, the policy and the dual
updater wait for their writers' side (``get_subscription_count``) before they send; that is not
enough. A reader that matches its writer after the writer matched it can lose the first
messages for good, transient-local durability notwithstanding (Fast DDS issue 3822 reports it
for late joiners; here, a recorder whose lambda reader never got lambda 0..149 of a run, which
failed ``./run.sh`` on a fresh clone).

So the reader's side is checked too. A follower (a node that must hold a run from its step 0:
the recorder, the policy, the dual updater, the Foxglove bridge, a launcher's monitor) runs a
:class:`StartGate` over its step readers. Once each of them has matched at least one writer, the
gate subscribes to :data:`READY_TOPIC`. The sim publishes that topic and, before step 0, waits
until it has ``wait_ready_subscribers`` readers on it. The topic carries no data: its readers
are the signal, counted by DDS, so no message of it can be lost.

A hand-started graph leaves ``wait_ready_subscribers`` at 0 and starts as before.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.subscription import Subscription
from std_msgs.msg import Empty

from acrl_sim.topics import READY_TOPIC

READY_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


def unheard(readers: Mapping[str, Subscription]) -> list[str]:
    """The topics of ``readers`` whose reader has matched no writer yet."""
    return [topic for topic, sub in readers.items() if sub.get_publisher_count() < 1]


class StartGate:
    """Subscribe ``node`` to :data:`READY_TOPIC` once each reader of ``readers`` has matched a
    writer (checked every ``period`` s on ``node``'s executor), then call ``on_ready``."""

    def __init__(
        self,
        node: Node,
        readers: Mapping[str, Subscription],
        period: float = 0.05,
        on_ready: Callable[[], None] | None = None,
    ) -> None:
        self.node, self.readers, self.on_ready = node, dict(readers), on_ready
        self.ready = False
        self.timer = node.create_timer(period, self._check)

    def _check(self) -> None:
        if self.ready or unheard(self.readers):
            return
        self.timer.cancel()
        self.ready = True
        self.node.create_subscription(Empty, READY_TOPIC, lambda _msg: None, READY_QOS)
        self.node.get_logger().info(
            f"hears a writer of {', '.join(sorted(self.readers))}: ready for step 0"
        )
        if self.on_ready is not None:
            self.on_ready()


def ready_publisher(node: Node):
    """The sim's side: a publisher of :data:`READY_TOPIC` whose readers it counts."""
    return node.create_publisher(Empty, READY_TOPIC, READY_QOS)
