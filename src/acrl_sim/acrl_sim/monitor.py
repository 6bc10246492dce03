"""GraphMonitor: an in-process subscriber that keeps every step message of a running graph.

Used by ``run_graph`` for its summary and by the integration tests to check the graph against
the offline cores. It spins in a background thread on its own rclpy context.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from acrl_sim import interfaces as itf


@dataclass
class Recording:
    """Decoded messages in arrival order."""

    pose_steps: list[int] = field(default_factory=list)
    poses: list[tuple[float, float]] = field(default_factory=list)
    rewards: list[list[float]] = field(default_factory=list)
    lambdas: list[list[float]] = field(default_factory=list)
    action_steps: list[int] = field(default_factory=list)
    actions: list[tuple[float, float]] = field(default_factory=list)
    diagnostics: dict[str, dict[str, int]] = field(default_factory=dict)

    def arrays(self) -> dict[str, np.ndarray]:
        return {
            "pose_steps": np.array(self.pose_steps, dtype=np.int64),
            "poses": np.array(self.poses, dtype=np.float64).reshape(-1, 2),
            "rewards": np.array(self.rewards, dtype=np.float64),
            "lambdas": np.array(self.lambdas, dtype=np.float64),
            "action_steps": np.array(self.action_steps, dtype=np.int64),
            "actions": np.array(self.actions, dtype=np.float64).reshape(-1, 2),
        }


class GraphMonitor:
    """Subscribe to pose, rewards, lambda, action and diagnostics; record them all."""

    def __init__(self, step_period: float = 0.1, domain_id: int | None = None) -> None:
        self.context = Context()
        kwargs = {} if domain_id is None else {"domain_id": domain_id}
        rclpy.init(context=self.context, **kwargs)
        self.node = Node("acrl_monitor", context=self.context)
        self.period_ns = round(step_period * 1e9)
        self.rec = Recording()
        self.lock = threading.Lock()
        n = self.node
        n.create_subscription(itf.PoseStamped, itf.POSE_TOPIC, self._pose, itf.STEP_QOS)
        n.create_subscription(
            itf.Float64MultiArray, itf.CONSTRAINT_REWARDS_TOPIC, self._rewards, itf.STEP_QOS
        )
        n.create_subscription(itf.Float64MultiArray, itf.LAMBDA_TOPIC, self._lambda, itf.STEP_QOS)
        n.create_subscription(itf.Vector3Stamped, itf.ACTION_TOPIC, self._action, itf.STEP_QOS)
        n.create_subscription(
            itf.DiagnosticArray, itf.DIAGNOSTICS_TOPIC, self._diagnostics, itf.DIAGNOSTICS_QOS
        )
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(n)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        try:
            while self.context.ok():
                self.executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - context shut down under us: stop quietly
            pass

    def _step(self, stamp: itf.Time) -> int:
        return round(itf.stamp_ns(stamp) / self.period_ns)

    def _pose(self, msg: itf.PoseStamped) -> None:
        with self.lock:
            self.rec.pose_steps.append(self._step(msg.header.stamp))
            self.rec.poses.append((msg.pose.position.x, msg.pose.position.y))

    def _rewards(self, msg: itf.Float64MultiArray) -> None:
        with self.lock:
            self.rec.rewards.append(list(msg.data))

    def _lambda(self, msg: itf.Float64MultiArray) -> None:
        with self.lock:
            self.rec.lambdas.append(list(msg.data))

    def _action(self, msg: itf.Vector3Stamped) -> None:
        with self.lock:
            self.rec.action_steps.append(self._step(msg.header.stamp))
            self.rec.actions.append((msg.vector.x, msg.vector.y))

    def _diagnostics(self, msg: itf.DiagnosticArray) -> None:
        with self.lock:
            for st in msg.status:
                self.rec.diagnostics[st.name] = {kv.key: int(kv.value) for kv in st.values}

    def counts(self) -> dict[str, int]:
        with self.lock:
            return {
                "poses": len(self.rec.poses),
                "rewards": len(self.rec.rewards),
                "lambdas": len(self.rec.lambdas),
                "actions": len(self.rec.actions),
            }

    def snapshot(self) -> Recording:
        with self.lock:
            return Recording(
                list(self.rec.pose_steps),
                list(self.rec.poses),
                [list(r) for r in self.rec.rewards],
                [list(r) for r in self.rec.lambdas],
                list(self.rec.action_steps),
                list(self.rec.actions),
                {k: dict(v) for k, v in self.rec.diagnostics.items()},
            )

    def close(self) -> None:
        self.context.try_shutdown()
        self._thread.join(timeout=2.0)
        self.node.destroy_node()
