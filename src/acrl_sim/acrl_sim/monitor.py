"""GraphMonitor: an in-process subscriber that keeps every step message of a running graph.

Used by ``run_graph`` for its summary and by the integration tests to check the graph against
the offline cores. It spins in a background thread on its own rclpy context.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from acrl_sim import interfaces as itf
from acrl_sim.auth import load_authenticator
from acrl_sim.launch import loopback_here
from acrl_sim.node_base import StepSubscription
from acrl_sim.start_gate import StartGate


@dataclass
class Recording:
    """Decoded messages in arrival order."""

    pose_steps: list[int] = field(default_factory=list)
    poses: list[tuple[float, float]] = field(default_factory=list)
    rewards: list[list[float]] = field(default_factory=list)
    lambdas: list[list[float]] = field(default_factory=list)
    action_steps: list[int] = field(default_factory=list)
    actions: list[tuple[float, float]] = field(default_factory=list)
    diagnostics: dict[str, dict[str, int]] = field(default_factory=dict)  # each node's latest
    # every node's counters as each /diagnostics message brought them: (node, counters)
    diagnostics_history: list[tuple[str, dict[str, int]]] = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "pose_steps": np.array(self.pose_steps, dtype=np.int64),
            "poses": np.array(self.poses, dtype=np.float64).reshape(-1, 2),
            "rewards": np.array(self.rewards, dtype=np.float64),
            "lambdas": np.array(self.lambdas, dtype=np.float64),
            "action_steps": np.array(self.action_steps, dtype=np.int64),
            "actions": np.array(self.actions, dtype=np.float64).reshape(-1, 2),
        }


class _RunArrays:
    """One run's rewards and lambdas by step, and how many steps from 0 on have arrived."""

    def __init__(self) -> None:
        self.by_step: dict[str, dict[int, list[float]]] = {"rewards": {}, "lambda": {}}
        self.prefix = {"rewards": 0, "lambda": 0}

    def add(self, what: str, step: int, values: list[float]) -> bool:
        """Keep the first values of a step; False for a step already held."""
        held = self.by_step[what]
        if step in held:
            return False
        held[step] = values
        while self.prefix[what] in held:
            self.prefix[what] += 1
        return True

    def complete(self) -> int:
        return self.prefix["rewards"] + self.prefix["lambda"]

    def rows(self, what: str) -> list[list[float]]:
        held = self.by_step[what]
        return [list(held[k]) for k in range(self.prefix[what])]


def _executor(context: Context):
    try:
        from rclpy.experimental import EventsExecutor

        return EventsExecutor(context=context)
    except ImportError:  # pragma: no cover
        return SingleThreadedExecutor(context=context)


def spin_in_background(context: Context, node: Node):
    """Spin ``node`` on its own ``context`` in a daemon thread until the context shuts down;
    returns the executor and the thread (an in-process reader of a graph)."""
    executor = _executor(context)
    executor.add_node(node)

    def spin() -> None:
        try:
            while context.ok():
                executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - context shut down under us: stop quietly
            pass

    thread = threading.Thread(target=spin, daemon=True)
    thread.start()
    return executor, thread


def stop_in_background(context: Context, node: Node, executor, thread: threading.Thread) -> None:
    """Undo :func:`spin_in_background`: shut the context down (the spin loop ends), wait for
    the thread, then shut the executor down and destroy the node. The executor is never shut
    down under a spin in progress (EventsExecutor then raises ``KeyError: Attempt to remove
    nonexistent callback``), nor left to the interpreter's exit (which can abort the process:
    ``terminate called without an active exception``)."""
    context.try_shutdown()
    thread.join(timeout=5.0)
    if not thread.is_alive():
        executor.shutdown()
    node.destroy_node()


class GraphMonitor:
    """Subscribe to pose, rewards, lambda, action and diagnostics; record the valid ones.

    ``full=False`` records poses (and diagnostics) only: a lighter load for benchmarks.

    Messages that break the contract (the same checks the nodes apply) are counted in
    ``rejected`` instead of recorded, so injected bad input does not spoil the recording.
    """

    def __init__(
        self,
        region_names: Sequence[str],
        step_period: float = 0.1,
        domain_id: int | None = None,
        full: bool = True,
        expect_lambda: bool = True,
        key_file: str = "",
        authenticate: bool = True,
    ) -> None:
        """``key_file``: the graph's key (:mod:`acrl_sim.auth`; '': ``$ACRL_KEY_FILE``), used
        unless ``authenticate`` is off."""
        self.names = list(region_names)
        self.rejected: dict[str, int] = {}
        self.pose_times: list[float] = []  # monotonic arrival time of each recorded pose
        self.context = Context()
        kwargs = {} if domain_id is None else {"domain_id": domain_id}
        loopback_here()  # the graph's own DDS settings, in this process too
        rclpy.init(context=self.context, **kwargs)
        self.node = Node("acrl_monitor", context=self.context)
        self.period_ns = round(step_period * 1e9)
        self.rec = Recording()
        self.lock = threading.Lock()
        n = self.node
        self.full = full
        qos = itf.STEP_READER_QOS
        auth = load_authenticator(key_file, authenticate)
        self.step_readers: list[StepSubscription] = []

        def reader(msg_type, topic: str, callback) -> StepSubscription:
            sub = StepSubscription(n, auth, msg_type, topic, callback, qos, on_drop=self._drop)
            self.step_readers.append(sub)
            return sub

        readers = {itf.POSE_TOPIC: reader(itf.PoseStamped, itf.POSE_TOPIC, self._pose)}
        if full:
            readers[itf.CONSTRAINT_REWARDS_TOPIC] = reader(
                itf.StepValues, itf.CONSTRAINT_REWARDS_TOPIC, self._rewards
            )
            lam = reader(itf.StepValues, itf.LAMBDA_TOPIC, self._lambda)
            if expect_lambda:
                readers[itf.LAMBDA_TOPIC] = lam
            readers[itf.ACTION_TOPIC] = reader(itf.Vector3Stamped, itf.ACTION_TOPIC, self._action)
        #: a follower of the run (:mod:`acrl_sim.start_gate`): ready once its readers hear
        self.gate = StartGate(n, readers)
        # the rewards and lambdas of each run identity seen, by step
        self.runs: dict[int, _RunArrays] = {}
        n.create_subscription(
            itf.DiagnosticArray, itf.DIAGNOSTICS_TOPIC, self._diagnostics, itf.DIAGNOSTICS_QOS
        )
        self.executor, self._thread = spin_in_background(self.context, n)

    def _step(self, stamp: itf.Time) -> int:
        return round(itf.stamp_ns(stamp) / self.period_ns)

    def _reject(self, key: str) -> None:
        self.rejected[key] = self.rejected.get(key, 0) + 1

    def _drop(self, key: str, _reason: str) -> None:
        """A message that failed authentication (``unauthenticated_pose``, ...)."""
        with self.lock:
            self._reject(key)

    def _pose(self, msg: itf.PoseStamped) -> None:
        with self.lock:
            try:
                xy = itf.read_pose(msg)
            except itf.BadMessage:
                return self._reject("pose")
            step = self._step(msg.header.stamp)
            if self.rec.pose_steps and step <= self.rec.pose_steps[-1]:
                return self._reject("pose_repeated")  # a lock-step re-send
            self.rec.pose_steps.append(step)
            self.rec.poses.append(xy)
            self.pose_times.append(time.monotonic())

    def _array(self, msg: itf.StepValues, what: str) -> None:
        """File the array under its run and step. Nothing assumes arrival order or that the
        first array seen is of this graph's run: the arrays of another run in the domain (a
        writer's transient-local history) are kept apart, and the graph's run is chosen when
        read."""
        with self.lock:
            try:
                if what == "lambda":
                    run, step, values = itf.read_lambda(msg, self.names, self.period_ns)
                else:
                    run, step, values = itf.read_values(msg, self.names, what, self.period_ns)
            except itf.BadMessage:
                return self._reject(what)
            if not self.runs.setdefault(run, _RunArrays()).add(what, step, values):
                self._reject(f"{what}_repeated")  # a lock-step re-send

    @property
    def run(self) -> int | None:
        """The graph's run: the run with the most arrays from step 0 on (the first seen on a
        tie); None before any step 0."""
        with self.lock:
            return self._run()

    def _run(self) -> int | None:
        best, most = None, 0
        for run, arrays in self.runs.items():
            if arrays.complete() > most:
                best, most = run, arrays.complete()
        return best

    def _arrays(self) -> tuple[list[list[float]], list[list[float]]]:
        """The graph's run's rewards and lambdas of steps 0, 1, ... (up to a missing step)."""
        run = self._run()
        if run is None:
            return [], []
        return self.runs[run].rows("rewards"), self.runs[run].rows("lambda")

    def _rewards(self, msg: itf.StepValues) -> None:
        self._array(msg, "rewards")

    def _lambda(self, msg: itf.StepValues) -> None:
        self._array(msg, "lambda")

    def _action(self, msg: itf.Vector3Stamped) -> None:
        with self.lock:
            try:
                a = itf.read_action(msg)
            except itf.BadMessage:
                return self._reject("action")
            step = self._step(msg.header.stamp)
            if self.rec.action_steps and step <= self.rec.action_steps[-1]:
                return self._reject("action_repeated")  # the answer to a re-send
            self.rec.action_steps.append(step)
            self.rec.actions.append(a)

    def _diagnostics(self, msg: itf.DiagnosticArray) -> None:
        with self.lock:
            for st in msg.status:
                counters = {kv.key: int(kv.value) for kv in st.values}
                self.rec.diagnostics[st.name] = counters
                self.rec.diagnostics_history.append((st.name, counters))

    def counts(self) -> dict[str, int]:
        with self.lock:
            run = self._run()
            prefix = self.runs[run].prefix if run is not None else {"rewards": 0, "lambda": 0}
            return {
                "poses": len(self.rec.poses),
                "rewards": prefix["rewards"],
                "lambdas": prefix["lambda"],
                "actions": len(self.rec.actions),
            }

    def snapshot(self) -> Recording:
        with self.lock:
            rewards, lambdas = self._arrays()
            return Recording(
                list(self.rec.pose_steps),
                list(self.rec.poses),
                rewards,
                lambdas,
                list(self.rec.action_steps),
                list(self.rec.actions),
                {k: dict(v) for k, v in self.rec.diagnostics.items()},
                list(self.rec.diagnostics_history),
            )

    def release_start(self) -> None:
        """Subscribe to the pose: the extra pose reader that a sim held for a hook
        (``run_graph(hold_start=True)``) waits for before step 0."""
        self.node.create_subscription(
            itf.PoseStamped, itf.POSE_TOPIC, lambda _msg: None, itf.STEP_READER_QOS
        )

    def close(self) -> None:
        stop_in_background(self.context, self.node, self.executor, self._thread)
        for sub in self.step_readers:  # count what never authenticated
            sub.flush()
