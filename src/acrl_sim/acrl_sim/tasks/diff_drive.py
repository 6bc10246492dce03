"""``diff_drive``: a differential-drive robot patrolling a walled arena, with a charging dock to
visit and hazards to keep out of. No ROS.

* **State** ``(x, y, theta)``: the pose in the arena ``[0, size]^2``, heading in radians
  (wrapped to ``(-pi, pi]``).
* **Action** ``(v, omega)``: forward speed in ``[v_min, v_max]`` m/s and turn rate in
  ``[-omega_max, omega_max]`` rad/s, held for one step of ``step_period`` seconds and
  integrated exactly along the arc (unicycle kinematics). The walls stop the robot: a pose
  outside the arena is clipped back to it (its heading kept).
* **Objective** r_0: patrol, the robot's counter-clockwise speed about the patrol centre as a
  fraction of ``v_max``: ``r_0 = (p' - p) . t / (v_max dt)`` where t is the unit tangent of
  the circle about the centre through the midpoint of the step. It lies in [-1, 1], and 1 is
  driving flat out around the centre.
* **Requirements** of two kinds: ``dock``, the fraction of the time within the charging dock's
  disc (time-in-region, as the thesis), and ``safe``, the fraction of the time outside every
  hazard disc (>= 0.99 by default). Both are indicators of the state landed in, s'.
* **Features** (the policy's input): ``x/size, y/size, cos theta, sin theta``, then for the
  dock and each hazard ``1[inside]`` and the distance to its edge over the arena size, so that a
  recurrent policy can integrate the dual clock from the pose alone.

On the graph the sim publishes the pose as ``nav_msgs/Odometry`` (default ``/odom``) and the
policy answers with ``geometry_msgs/TwistStamped`` (default ``/cmd_vel``, what Jazzy's
``diff_drive_controller`` reads): a real robot's driver serves the same two topics
(``acrl_sim.task_messages``).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from acrl_sim.tasks.api import (
    SPEC_KEYS,
    Disc,
    Task,
    TaskError,
    TaskSpec,
    TopView,
    check_keys,
    parse_spec,
    take,
)

DEFAULT_SPEC = TaskSpec(
    requirements=(0.2, 0.99),
    eta=0.2,
    epoch=1,
    margin=0.01,
    lambda_max=3.0,
    lambda_scale=3.0,
    episode_steps=100,
    run_steps=3000,
    reward_floor=1.0,
)
WORLD_KEYS = {
    "size",
    "step_period",
    "v_min",
    "v_max",
    "omega_max",
    "patrol_center",
    "patrol_radius",
    "dock",
    "hazards",
}


def _disc(data: Any, where: str) -> tuple[tuple[float, float], float]:
    d = check_keys(data, {"center", "radius"}, where)
    c = take(d, "center", list, None, where)
    if c is None or len(c) != 2:
        raise TaskError(f"{where}.center: expected [x, y]")
    r = take(d, "radius", float, None, where)
    if r is None or r <= 0:
        raise TaskError(f"{where}.radius: expected a number > 0")
    return (float(c[0]), float(c[1])), r


class DiffDriveTask(Task):
    """Unicycle patrol with a dock requirement and hazard discs (see the module)."""

    name: ClassVar[str] = "diff_drive"
    state_names = ("x", "y", "theta")
    action_names = ("v", "omega")
    constraint_names = ("dock", "safe")
    objective_name = "patrol"
    state_message: ClassVar[str] = "nav_msgs/Odometry"
    action_message: ClassVar[str] = "geometry_msgs/TwistStamped"

    def __init__(
        self,
        spec: TaskSpec = DEFAULT_SPEC,
        size: float = 10.0,
        step_period: float = 0.5,
        v_min: float = 0.0,
        v_max: float = 1.0,
        omega_max: float = 2.0,
        patrol_center: tuple[float, float] = (5.0, 5.0),
        patrol_radius: float = 3.0,
        dock: tuple[tuple[float, float], float] = ((8.5, 1.5), 1.0),
        hazards: tuple[tuple[tuple[float, float], float], ...] = (
            ((5.0, 5.0), 1.2),
            ((2.0, 5.0), 0.8),
        ),
        source: str = "<defaults>",
    ) -> None:
        super().__init__(spec, source)
        if not (size > 0 and step_period > 0 and v_max > v_min and omega_max > 0):
            raise TaskError(f"{source}: need size, step_period, omega_max > 0 and v_max > v_min")
        self.size, self.step_period = float(size), float(step_period)
        self.v_min, self.v_max, self.omega_max = float(v_min), float(v_max), float(omega_max)
        self.patrol_center = np.asarray(patrol_center, dtype=np.float64)
        self.patrol_radius = float(patrol_radius)
        self.dock = (tuple(map(float, dock[0])), float(dock[1]))
        self.hazards = tuple((tuple(map(float, c)), float(r)) for c, r in hazards)
        self._centers = np.array([self.dock[0]] + [c for c, _ in self.hazards])
        self._radii = np.array([self.dock[1]] + [r for _, r in self.hazards])

    @classmethod
    def from_config(cls, data: dict | None, source: str = "<dict>") -> DiffDriveTask:
        try:
            top = check_keys(data, SPEC_KEYS | {"task", "world"}, "<top>")
            w = check_keys(top.get("world"), WORLD_KEYS, "world")
            kw: dict[str, Any] = {}
            for key in ("size", "step_period", "v_min", "v_max", "omega_max", "patrol_radius"):
                if key in w:
                    kw[key] = take(w, key, float, None, "world")
            if "patrol_center" in w:
                c = take(w, "patrol_center", list, None, "world")
                if len(c) != 2:
                    raise TaskError("world.patrol_center: expected [x, y]")
                kw["patrol_center"] = (float(c[0]), float(c[1]))
            if "dock" in w:
                kw["dock"] = _disc(w["dock"], "world.dock")
            if "hazards" in w:
                raw = take(w, "hazards", list, None, "world")
                kw["hazards"] = tuple(_disc(h, f"world.hazards[{i}]") for i, h in enumerate(raw))
            spec = parse_spec(top, DEFAULT_SPEC, len(cls.constraint_names))
            return cls(spec, source=source, **kw)
        except TaskError as exc:
            raise TaskError(f"{source}: {exc}") from None

    def config(self) -> dict[str, Any]:
        return {
            "world": {
                "size": self.size,
                "step_period": self.step_period,
                "v_min": self.v_min,
                "v_max": self.v_max,
                "omega_max": self.omega_max,
                "patrol_center": self.patrol_center.tolist(),
                "patrol_radius": self.patrol_radius,
                "dock": {"center": list(self.dock[0]), "radius": self.dock[1]},
                "hazards": [{"center": list(c), "radius": r} for c, r in self.hazards],
            }
        }

    @property
    def action_low(self) -> np.ndarray:
        return np.array([self.v_min, -self.omega_max])

    @property
    def action_high(self) -> np.ndarray:
        return np.array([self.v_max, self.omega_max])

    def reset(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """Uniform poses in the arena, a margin of 0.5 from the walls, any heading."""
        xy = rng.uniform(0.5, self.size - 0.5, size=(n, 2))
        theta = rng.uniform(-np.pi, np.pi, size=(n, 1))
        return np.concatenate([xy, theta], axis=1)

    def step(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Exact arc integration of ``(v, omega)`` over ``step_period``, walls clipped."""
        s = np.asarray(states, dtype=np.float64)
        v, w = actions[:, 0], actions[:, 1]
        dt, th = self.step_period, s[:, 2]
        dth = w * dt
        small = np.abs(dth) < 1e-9
        safe = np.where(small, 1.0, dth)
        # along the arc: chord of length v dt sinc(dth/2) at heading th + dth/2
        factor = np.where(small, 1.0, np.sin(safe / 2.0) / (safe / 2.0))
        dist = v * dt * factor
        mid = th + dth / 2.0
        x = np.clip(s[:, 0] + dist * np.cos(mid), 0.0, self.size)
        y = np.clip(s[:, 1] + dist * np.sin(mid), 0.0, self.size)
        th2 = np.angle(np.exp(1j * (th + dth)))
        return np.stack([x, y, th2], axis=1)

    def _inside(self, states: np.ndarray) -> np.ndarray:
        d2 = ((states[:, None, :2] - self._centers) ** 2).sum(axis=-1)
        return d2 <= self._radii**2  # (N, 1 + hazards)

    def constraint_rewards(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        inside = self._inside(np.asarray(s2, dtype=np.float64))
        dock = inside[:, 0]
        safe = ~inside[:, 1:].any(axis=1)
        return np.stack([dock, safe], axis=1).astype(np.float64)

    def objective_reward(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        p, p2 = np.asarray(s)[:, :2], np.asarray(s2)[:, :2]
        mid = 0.5 * (p + p2) - self.patrol_center
        norm = np.linalg.norm(mid, axis=1, keepdims=True)
        tangent = np.stack([-mid[:, 1], mid[:, 0]], axis=1) / np.maximum(norm, 1e-9)
        tangent = np.where(norm > 1e-6, tangent, 0.0)
        return ((p2 - p) * tangent).sum(axis=1) / (self.v_max * self.step_period)

    @property
    def feature_names(self) -> tuple[str, ...]:
        names = ["dock"] + [f"hazard_{i}" for i in range(len(self.hazards))]
        return (
            "x",
            "y",
            "cos_theta",
            "sin_theta",
            *(f"in_{n}" for n in names),
            *(f"edge_{n}" for n in names),
        )

    def features(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64).reshape(-1, 3)
        dist = np.linalg.norm(s[:, None, :2] - self._centers, axis=-1)
        inside = (dist**2 <= self._radii**2).astype(np.float64)
        edge = np.clip((dist - self._radii) / self.size, -1.0, 1.0)
        return np.concatenate(
            [s[:, :2] / self.size, np.cos(s[:, 2:3]), np.sin(s[:, 2:3]), inside, edge], axis=1
        )

    def top_view(self) -> TopView:
        ang = np.linspace(0, 2 * np.pi, 65)
        path = tuple(
            (
                float(self.patrol_center[0] + self.patrol_radius * np.cos(t)),
                float(self.patrol_center[1] + self.patrol_radius * np.sin(t)),
            )
            for t in ang
        )
        discs = (Disc("dock", self.dock[0], self.dock[1], "region"),) + tuple(
            Disc(f"hazard {i}", c, r, "hazard") for i, (c, r) in enumerate(self.hazards)
        )
        return TopView(0, 1, (0.0, self.size, 0.0, self.size), heading=2, discs=discs, path=path)
