"""What every acrl node shares: declared parameters, drop counters, and the Jazzy ``main()``."""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Callable
from typing import Any

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.task import Future

from acrl_sim import interfaces as itf


class AcrlNode(Node):
    """A Node with declared-and-read parameters, counters of dropped input, and ``/diagnostics``.

    ``done`` is a future a node completes to end ``main()`` cleanly (e.g. after ``max_steps``).
    """

    def __init__(self, name: str, **kwargs: Any) -> None:
        super().__init__(name, **kwargs)
        self.counters: dict[str, int] = {}
        self.done = Future()
        self._diagnostics_pub = self.create_publisher(
            itf.DiagnosticArray, itf.DIAGNOSTICS_TOPIC, itf.DIAGNOSTICS_QOS
        )
        self._diagnostics_dirty = False
        self.create_timer(1.0, self._publish_diagnostics_if_dirty)

    def param(self, name: str, default: Any, description: str) -> Any:
        """Declare ``name`` with a default and a descriptor, and return its value."""
        self.declare_parameter(name, default, ParameterDescriptor(description=description))
        return self.get_parameter(name).value

    def count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n
        self._diagnostics_dirty = True

    def drop(self, key: str, reason: str) -> None:
        """Count a dropped message under ``dropped_<key>`` and log it (at most once a second)."""
        self.count(f"dropped_{key}")
        self.get_logger().warning(f"dropped {key} message: {reason}", throttle_duration_sec=1.0)

    def create_step_publisher(self, msg_type: Any, topic: str) -> StepPublisher:
        """A writer of a step topic (:data:`acrl_sim.interfaces.STEP_QOS`, keep-all)."""
        return StepPublisher(self, self.create_publisher(msg_type, topic, itf.STEP_QOS))

    def publish_diagnostics(self) -> None:
        stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(itf.make_diagnostics(self.get_name(), self.counters, stamp))
        self._diagnostics_dirty = False

    def _publish_diagnostics_if_dirty(self) -> None:
        if self._diagnostics_dirty:
            self.publish_diagnostics()


class StepPublisher:
    """A step topic's keep-all writer, which waits for a reader instead of losing a message.

    Its history holds what some reader has not acknowledged, up to Fast DDS's 5000 samples. A
    reader that far behind (a recorder the OS starved, a process stopped in a debugger) makes
    a write fail after Fast DDS's blocking time; the write is then tried again until the reader
    catches up, or unmatches (its process gone), or the node is stopped. The wait is counted
    (``waits_<topic>``) and logged in one line every few seconds, naming the topic."""

    def __init__(self, node: AcrlNode, publisher: Publisher) -> None:
        self.node, self.publisher = node, publisher
        self.topic_name = publisher.topic_name
        self._key = f"waits_{self.topic_name.rsplit('/', 1)[-1]}"

    def publish(self, msg: Any) -> None:
        while True:
            try:
                self.publisher.publish(msg)
                return
            except _rclpy.RCLError as exc:
                if "cannot publish data" not in str(exc):
                    raise
            if self.node.done.done():  # stopped (Ctrl-C) while waiting: say what is not sent
                self.node.get_logger().error(
                    f"{self.topic_name}: stopping with a message unsent (a reader is "
                    f"{itf.STEP_WRITER_HISTORY} messages behind)"
                )
                return
            self.node.count(self._key)
            self.node.get_logger().warning(
                f"{self.topic_name}: a reader is {itf.STEP_WRITER_HISTORY} messages behind; "
                "waiting for it",
                throttle_duration_sec=5.0,
            )

    def get_subscription_count(self) -> int:
        return self.publisher.get_subscription_count()

    def wait_for_all_acked(self, timeout: Any) -> bool:
        return self.publisher.wait_for_all_acked(timeout)


class FatalNodeError(RuntimeError):
    """Raised by a node constructor for a one-line error and a non-zero exit."""


def make_executor() -> Any:
    """EventsExecutor (about 2x the lock-step rate of SingleThreadedExecutor here)."""
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    except ImportError:  # pragma: no cover - every Jazzy rclpy has it
        return SingleThreadedExecutor()


def _stop_between_callbacks(node: AcrlNode) -> None:
    """Ctrl-C (SIGINT) completes ``node.done``: the node stops when its current callback has
    returned, not with a KeyboardInterrupt raised inside it (which the executor would log as a
    failed callback); a second Ctrl-C interrupts at once."""

    def on_sigint(signum, frame) -> None:
        if node.done.done():
            signal.default_int_handler(signum, frame)
        node.done.set_result(0)

    signal.signal(signal.SIGINT, on_sigint)


def run_node(factory: Callable[[], AcrlNode], args: list[str] | None = None) -> int:
    """The Jazzy ``main()``: init, spin until shutdown or ``node.done``, clean up."""
    rclpy.init(args=args)
    node = None
    code = 0
    try:
        node = factory()
        _stop_between_callbacks(node)
        executor = make_executor()
        executor.add_node(node)
        # spin_once in a loop: EventsExecutor.spin_until_future_complete busy-waits forever
        # in this rclpy (7.1.6) when a timer completes the future
        while rclpy.ok() and not node.done.done():
            executor.spin_once(timeout_sec=0.1)
        if node.done.done() and isinstance(node.done.result(), int):
            code = node.done.result()
    except FatalNodeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            # final counters, while the context is still up
            with contextlib.suppress(Exception):
                node.publish_diagnostics()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
