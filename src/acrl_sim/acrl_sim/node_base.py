"""What every acrl node shares: declared parameters, drop counters, the step topics' writers
and readers (authenticated with the graph's key, :mod:`acrl_sim.auth`), and the Jazzy
``main()``."""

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
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.task import Future

from acrl_interfaces.msg import StepAuth
from acrl_sim import auth as au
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
        self._auth: au.Authenticator | None | bool = False  # False: not loaded yet
        self.step_readers: list[StepSubscription] = []
        self._drop_kinds_logged: set[str] = set()

    @property
    def authenticator(self) -> au.Authenticator | None:
        """The graph's key (``key_file`` or ``$ACRL_KEY_FILE``), loaded when the node makes its
        first step writer or reader; None with ``authenticate:=false``."""
        if self._auth is False:
            key_file = self.param(
                "key_file",
                "",
                f"The graph's key file (0600); '': ${au.KEY_ENV}. Step messages are sent and "
                "taken only with a valid tag (acrl_sim.auth).",
            )
            on = self.param(
                "authenticate",
                True,
                "Tag and check step messages with the graph's key; false: a graph with a "
                "foreign driver that cannot sign (anyone on the DDS domain can then inject).",
            )
            try:
                self._auth = au.load_authenticator(key_file, on)
            except au.AuthError as exc:
                raise FatalNodeError(str(exc)) from None
            if self._auth is None:
                self.get_logger().warning("authentication off: step messages are not checked")
        return self._auth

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

    def drop_once(self, key: str, reason: str) -> None:
        """Count ``dropped_<key>``; log the first of each kind only (a forged flood is counted
        on /diagnostics, not logged line by line)."""
        self.count(f"dropped_{key}")
        if key not in self._drop_kinds_logged:
            self._drop_kinds_logged.add(key)
            self.get_logger().warning(
                f"dropped {key} message: {reason} (further ones are counted on /diagnostics)"
            )

    def create_step_publisher(
        self, msg_type: Any, topic: str, tagged: bool = True
    ) -> StepPublisher:
        """A writer of a step topic (:data:`acrl_sim.interfaces.STEP_QOS`, keep-all), which
        tags what it sends when the graph has a key (``tagged``: /clock is not, see
        :mod:`acrl_sim.auth`)."""
        return StepPublisher(self, msg_type, topic, self.authenticator if tagged else None)

    def create_step_subscription(
        self, msg_type: Any, topic: str, callback: Callable, qos: Any = None, raw: bool = False
    ) -> StepSubscription:
        """A reader of a step topic that hands ``callback`` only authenticated messages."""
        sub = StepSubscription(
            self,
            self.authenticator,
            msg_type,
            topic,
            callback,
            qos or itf.STEP_READER_QOS,
            raw=raw,
            on_drop=self.drop_once,
        )
        self.step_readers.append(sub)
        return sub

    def flush_step_readers(self) -> None:
        """Count what never authenticated (the node is stopping)."""
        for sub in self.step_readers:
            sub.flush()

    def publish_diagnostics(self) -> None:
        stamp = self.get_clock().now().to_msg()
        self._diagnostics_pub.publish(itf.make_diagnostics(self.get_name(), self.counters, stamp))
        self._diagnostics_dirty = False

    def _publish_diagnostics_if_dirty(self) -> None:
        if self._diagnostics_dirty:
            self.publish_diagnostics()


class StepPublisher:
    """A step topic's keep-all writer, which waits for a reader instead of losing a message,
    and, with a key, tags each message: a ``StepValues`` in its own ``tag`` field, any other
    type on ``<topic>/auth`` just before it.

    Its history holds what some reader has not acknowledged, up to Fast DDS's 5000 samples. A
    reader that far behind (a recorder the OS starved, a process stopped in a debugger) makes
    a write fail after Fast DDS's blocking time; the write is then tried again until the reader
    catches up, or unmatches (its process gone), or the node is stopped. The wait is counted
    (``waits_<topic>``) and logged in one line every few seconds, naming the topic."""

    def __init__(
        self, node: AcrlNode, msg_type: Any, topic: str, auth: au.Authenticator | None
    ) -> None:
        self.node, self.auth = node, auth
        self.publisher = node.create_publisher(msg_type, topic, itf.STEP_QOS)
        self.topic_name = self.publisher.topic_name
        self.is_values = msg_type is itf.StepValues
        self.auth_publisher: Publisher | None = None
        if auth is not None and not self.is_values:
            _require_stamp(msg_type, topic)
            self.auth_publisher = node.create_publisher(
                StepAuth, au.auth_topic(self.topic_name), itf.STEP_QOS
            )
        self._key = f"waits_{self.topic_name.rsplit('/', 1)[-1]}"

    def publish(self, msg: Any, run: int = 0) -> None:
        """Send ``msg`` of ``run`` (a StepValues names its own run)."""
        if self.auth is None:
            return self._send(self.publisher, msg)
        self.publish_raw(serialize_message(msg), msg.run if self.is_values else run)

    def publish_raw(self, raw: bytes, run: int = 0) -> None:
        """Send serialized bytes as they are (a bag's), tagged for ``run`` (a StepValues is
        tagged for its own run)."""
        if self.auth is None:
            return self._send(self.publisher, raw)
        if self.is_values:
            return self._send(self.publisher, au.sign_inline(self.auth, self.topic_name, raw))
        stamp = au.cdr_stamp_ns(raw)
        if stamp is None:
            raise ValueError(f"{self.topic_name}: a message without a stamp cannot be tagged")
        tag = self.auth.tag(self.topic_name, int(run), stamp, raw)
        self._send(self.auth_publisher, au.encode_auth(stamp, int(run), tag))
        self._send(self.publisher, raw)

    def _send(self, publisher: Publisher, msg: Any) -> None:
        while True:
            try:
                publisher.publish(msg)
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
        """The data's readers (a viewer that checks no tags among them); that each follower
        hears the tags too is its start gate's to say (:mod:`acrl_sim.start_gate`)."""
        return self.publisher.get_subscription_count()

    def wait_for_all_acked(self, timeout: Any) -> bool:
        ok = self.publisher.wait_for_all_acked(timeout)
        if self.auth_publisher is not None:
            ok = self.auth_publisher.wait_for_all_acked(timeout) and ok
        return ok


class ReaderWait:
    """Hold a step writer's messages until ``wait`` readers match, once: from then on it never
    holds again. A reader lost mid-run must not stall lock-step: a recorder stopped longer than
    the DDS lease (Fast DDS's default 20 s) is dropped by its writers' participants, and a
    held-back answer would wait for it, silently, until it came back or for good. The first
    time the count falls short it is counted (``readers_lost_<topic>``) and logged in one line,
    and the messages go on to the readers that are left."""

    def __init__(self, node: AcrlNode, writer: StepPublisher, wait: int) -> None:
        self.node, self.writer, self.wait = node, writer, wait
        self.opened = self.short = False
        self._key = f"readers_lost_{writer.topic_name.rsplit('/', 1)[-1]}"

    def open(self) -> bool:
        """True once ``wait`` readers have matched (and ever after)."""
        n = self.writer.get_subscription_count()
        if n >= self.wait:
            self.opened = True
            self.short = False
            return True
        if self.opened and not self.short:
            self.short = True
            self.node.count(self._key)
            self.node.get_logger().warning(
                f"{self.writer.topic_name}: {n} of the {self.wait} readers it waited for are "
                "left; going on without the others"
            )
        return self.opened


class StepSubscription:
    """A step topic's reader. With a key it hands ``callback`` only what is authenticated,
    deserialized (or the bytes, ``raw``): a ``StepValues`` by its own tag; any other type by
    its ``/auth`` tags, paired with the messages (:class:`acrl_sim.auth.TagMatcher`). The rest
    goes to ``on_drop(kind, reason)`` as ``unauthenticated_<topic>`` /
    ``unmatched_tag_<topic>``. ``last_run`` is the run of the last message handed on (0
    without a key). Without a key it is a plain reader. Works on any rclpy node (a launcher's
    monitor)."""

    def __init__(
        self,
        node: Node,
        auth: au.Authenticator | None,
        msg_type: Any,
        topic: str,
        callback: Callable,
        qos: Any,
        raw: bool = False,
        on_drop: Callable[[str, str], None] | None = None,
    ) -> None:
        self.msg_type, self.callback, self.raw = msg_type, callback, raw
        self.last_run = 0
        self.auth_sub = None
        self.matcher: au.TagMatcher | None = None
        if auth is None:
            self.sub = node.create_subscription(msg_type, topic, callback, qos, raw=raw)
            self.topic_name = self.sub.topic_name
            return
        _require_stamp(msg_type, topic)
        report = on_drop or (lambda kind, reason: None)
        self._report, self.auth = report, auth
        if msg_type is itf.StepValues:
            self.sub = node.create_subscription(msg_type, topic, self._on_inline, qos, raw=True)
            self.topic_name = self.sub.topic_name
            self._unauthenticated = f"unauthenticated_{self.topic_name.rsplit('/', 1)[-1]}"
            return
        self.sub = node.create_subscription(msg_type, topic, self._on_data, qos, raw=True)
        self.topic_name = self.sub.topic_name
        name = self.topic_name.rsplit("/", 1)[-1]
        self.matcher = au.TagMatcher(
            auth, self.topic_name, lambda kind, reason: report(f"{kind}_{name}", reason)
        )
        self.auth_sub = node.create_subscription(
            StepAuth, au.auth_topic(self.topic_name), self._on_tag, qos, raw=True
        )

    def _on_inline(self, raw: bytes) -> None:
        raw = bytes(raw)
        run, why = au.check_inline(self.auth, self.topic_name, raw)
        if run is None:
            return self._report(self._unauthenticated, why)
        self._deliver([(run, raw)])

    def _on_data(self, raw: bytes) -> None:
        self._deliver(self.matcher.message(bytes(raw)))

    def _on_tag(self, raw: bytes) -> None:
        decoded = au.decode_auth(bytes(raw))
        if decoded is None:
            return self._report(f"unmatched_tag_{self.topic_name.rsplit('/', 1)[-1]}", "malformed")
        self._deliver(self.matcher.tag(*decoded))

    def _deliver(self, items: list[tuple[int, bytes]]) -> None:
        for run, raw in items:
            self.last_run = run
            self.callback(raw if self.raw else deserialize_message(raw, self.msg_type))

    def get_publisher_count(self) -> int:
        n = self.sub.get_publisher_count()
        if self.auth_sub is not None:
            n = min(n, self.auth_sub.get_publisher_count())
        return n

    def flush(self) -> None:
        if self.matcher is not None:
            self.matcher.flush()


def _require_stamp(msg_type: Any, topic: str) -> None:
    """A tag names its message's stamp: refuse a type that does not start with one (a Header,
    or the Clock's Time), e.g. an unstamped Twist, in one line."""
    fields = msg_type.get_fields_and_field_types()
    if next(iter(fields.values()), "") not in ("std_msgs/Header", "builtin_interfaces/Time"):
        raise FatalNodeError(
            f"{topic}: {msg_type.__name__} carries no stamp, so it cannot be authenticated; "
            "run the graph with authenticate:=false"
        )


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
                node.flush_step_readers()
                node.publish_diagnostics()
            node.destroy_node()
        rclpy.try_shutdown()
    return code
