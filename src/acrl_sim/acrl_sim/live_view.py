"""The live view of a run for the Foxglove app, without rclpy: what ``foxglove_bridge`` serves.

:class:`LiveView` follows the graph's messages step by step and turns them into the payloads
of the bridge's Foxglove channels. Every payload carries the step it belongs to:

======================  ============================================================
channel                 payload
======================  ============================================================
``/acrl/pose``          ``{"step", "x", "y"}``: s_t, from the pose stamp's step
``/acrl/action``        ``{"step", "x", "y"}``: a_t, the action answering pose t
``/acrl/lambda``        ``{"step", <region>: lambda_t, ...}``
``/acrl/time_fraction`` ``{"step", "from_step", <region>: fraction, ..., "requirement":
                        {<region>: c_i}, "met": {<region>: bool}}``: the share of steps
                        from_step..step spent in each region (r_i of the task's world)
``/acrl/scene``         ``foxglove.SceneUpdate`` in frame ``map``: the square, each region
                        as a translucent disc labelled with its name, c_i and its running
                        fraction, the agent and its recent path
======================  ============================================================

A lambda's step is the one the message carries (the topic contract), so it is exact even for
a bridge that joined a run late and was served the writer's history. The running fraction
counts from the first pose of the run the view has seen: ``from_step`` is 0 when it saw the run
from its start; a pose that skips steps restarts the count at its step (``pose_gaps``), one
that repeats a step (a lock-step re-send) is ignored (``repeated_poses``), one from before the
current step is dropped (``dropped_stale_poses``).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from acrl_sim.interfaces import FRAME_ID, REGION_COLORS
from acrl_sim.world import TaskConfig, World


def is_loopback(host: str) -> bool:
    """``localhost`` or an address in 127.0.0.0/8 or ::1: where the bridge may serve its
    unauthenticated stream without being told it is public."""
    import ipaddress

    try:
        return host == "localhost" or ipaddress.ip_address(host).is_loopback
    except ValueError:  # a host name other than localhost
        return False


def labelled_disc(eid: str, frame: str, stamp, center, radius: float, rgb, label: str):
    """A translucent disc with its label above it, as one ``foxglove`` ``SceneEntity``."""
    from foxglove.messages import (
        Color,
        CylinderPrimitive,
        Pose,
        Quaternion,
        SceneEntity,
        TextPrimitive,
        Vector3,
    )

    r, g, b = rgb
    cx, cy = float(center[0]), float(center[1])

    def pose(z: float) -> Pose:
        return Pose(position=Vector3(x=cx, y=cy, z=z), orientation=Quaternion(w=1.0))

    return SceneEntity(
        timestamp=stamp,
        frame_id=frame,
        id=eid,
        cylinders=[
            CylinderPrimitive(
                pose=pose(0.0),
                size=Vector3(x=2 * float(radius), y=2 * float(radius), z=0.02),
                bottom_scale=1.0,
                top_scale=1.0,
                color=Color(r=r, g=g, b=b, a=0.35),
            )
        ],
        texts=[
            TextPrimitive(
                pose=pose(0.1),
                billboard=True,
                font_size=14.0,
                scale_invariant=True,
                color=Color(r=r, g=g, b=b, a=1.0),
                text=label,
            )
        ],
    )


def json_schema(properties: dict[str, Any]) -> dict[str, Any]:
    return {"type": "object", "properties": properties}


class LiveView:
    """State of the run on view; ``on_*`` return the payload to serve (or None: nothing)."""

    def __init__(self, task: TaskConfig, step_period_ns: int, path_length: int = 200) -> None:
        self.task, self.world = task, World(task)
        self.names = task.region_names
        self.period_ns = step_period_ns
        self.path: deque[tuple[float, float]] = deque(maxlen=max(1, path_length))
        self.step: int | None = None  #: the step of the latest pose
        self.from_step = 0
        self.inside = np.zeros(task.num_regions, dtype=np.int64)  #: steps inside, per region
        self.counters = {
            "run_starts": 0,
            "pose_gaps": 0,
            "repeated_poses": 0,
            "dropped_stale_poses": 0,
        }
        self.event: str | None = None  #: the counter the last pose moved, if any

    # -- schemas of the JSON channels ----------------------------------------------------------
    def schemas(self) -> dict[str, dict[str, Any]]:
        num = {"type": "number"}
        per_region = {n: num for n in self.names}
        xy = json_schema({"step": {"type": "integer"}, "x": num, "y": num})
        return {
            "pose": xy,
            "action": xy,
            "lambda": json_schema({"step": {"type": "integer"}, **per_region}),
            "time_fraction": json_schema(
                {
                    "step": {"type": "integer"},
                    "from_step": {"type": "integer"},
                    **per_region,
                    "requirement": json_schema(per_region),
                    "met": json_schema({n: {"type": "boolean"} for n in self.names}),
                }
            ),
        }

    def log_time(self, step: int) -> int:
        """The sim time of ``step`` in ns: the Foxglove timeline runs on the graph's clock."""
        return step * self.period_ns

    # -- messages ------------------------------------------------------------------------------
    def on_pose(self, step: int, x: float, y: float) -> tuple[dict, dict] | None:
        """(pose payload, time-fraction payload) for the pose of ``step``, or None if dropped."""
        self.event = None
        if step == self.step:
            return self._count("repeated_poses")  # a lock-step re-send (step 0's too)
        if step == 0:
            self._count("run_starts")
            self._restart(0)
        elif self.step is None:
            self._restart(step)  # joined a run under way
        elif step < self.step:
            return self._count("dropped_stale_poses")
        elif step > self.step + 1:
            self._count("pose_gaps")
            self._restart(step)
        self.step = step
        self.inside += self.world.constraint_rewards(np.array([[x, y]]))[0].astype(np.int64)
        self.path.append((x, y))
        n = step - self.from_step + 1
        frac = {name: float(self.inside[i]) / n for i, name in enumerate(self.names)}
        req = {name: float(c) for name, c in zip(self.names, self.task.requirements, strict=True)}
        fraction = {
            "step": step,
            "from_step": self.from_step,
            **frac,
            "requirement": req,
            "met": {name: frac[name] >= req[name] for name in self.names},
        }
        return {"step": step, "x": x, "y": y}, fraction

    def _count(self, event: str) -> None:
        self.counters[event] += 1
        self.event = event

    def _restart(self, step: int) -> None:
        self.from_step, self.step = step, None
        self.inside[:] = 0
        self.path.clear()

    def on_action(self, step: int, ax: float, ay: float) -> dict:
        return {"step": step, "x": ax, "y": ay}

    def on_lambda(self, step: int, values: list[float]) -> dict:
        """``step``: the step the multiplier is in force at (the message carries it)."""
        return {"step": step, **dict(zip(self.names, values, strict=True))}

    # -- the 3D scene --------------------------------------------------------------------------
    def scene(self):
        """A ``foxglove.SceneUpdate`` of the whole picture (sent whole: a late viewer gets all)."""
        from foxglove.messages import (
            Color,
            LinePrimitive,
            Point3,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            SpherePrimitive,
            Timestamp,
            Vector3,
        )

        ns = self.log_time(self.step or 0)
        stamp = Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)

        def pose(x: float, y: float, z: float = 0.0) -> Pose:
            return Pose(position=Vector3(x=x, y=y, z=z), orientation=Quaternion(w=1.0))

        def entity(eid: str, **prims) -> SceneEntity:
            return SceneEntity(timestamp=stamp, frame_id=FRAME_ID, id=eid, **prims)

        size = float(self.task.size)
        corners = [(0, 0), (size, 0), (size, size), (0, size), (0, 0)]
        grey = Color(r=0.5, g=0.5, b=0.5, a=1.0)
        entities = [
            entity(
                "bounds",
                lines=[
                    LinePrimitive(
                        pose=pose(0, 0),
                        thickness=0.05,
                        points=[Point3(x=float(x), y=float(y)) for x, y in corners],
                        color=grey,
                    )
                ],
            )
        ]
        n = (self.step - self.from_step + 1) if self.step is not None else 0
        for i, reg in enumerate(self.task.regions):
            label = f"{reg.name}  c = {float(reg.requirement):.2f}"
            if n:
                label += f"  now {self.inside[i] / n:.3f}"
            rgb = REGION_COLORS[i % len(REGION_COLORS)]
            entities.append(
                labelled_disc(
                    f"region/{reg.name}", FRAME_ID, stamp, reg.center, reg.radius, rgb, label
                )
            )
        if self.path:
            x, y = self.path[-1]
            dark = Color(r=0.1, g=0.1, b=0.1, a=1.0)
            entities.append(
                entity(
                    "agent",
                    spheres=[
                        SpherePrimitive(
                            pose=pose(x, y, 0.15), size=Vector3(x=0.3, y=0.3, z=0.3), color=dark
                        )
                    ],
                    lines=[
                        LinePrimitive(
                            pose=pose(0, 0),
                            thickness=0.03,
                            points=[Point3(x=px, y=py, z=0.05) for px, py in self.path],
                            color=Color(r=0.1, g=0.1, b=0.1, a=0.6),
                        )
                    ],
                )
            )
        return SceneUpdate(entities=entities)


def layout(task: TaskConfig):
    """A Foxglove layout for the bridge's channels: the 3D scene beside plots of each region's
    running time fraction against its c_i, and of lambda."""
    return plot_layout(task.region_names, "/acrl/time_fraction", "time fraction", FRAME_ID)


def plot_layout(names, averages: str, what: str, frame: str):
    """The 3D scene beside plots of each requirement's running average on channel
    ``averages`` against its c_i, and of lambda (``/acrl/lambda``)."""
    import foxglove.layouts as fl

    fraction = [
        s
        for n in names
        for s in (
            fl.PlotSeries(value=f"{averages}.{n}", label=f"{n} {what}"),
            fl.PlotSeries(value=f"{averages}.requirement.{n}", label=f"{n} c"),
        )
    ]
    lam = [fl.PlotSeries(value=f"/acrl/lambda.{n}", label=f"{n} lambda") for n in names]
    plots = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(
                content=fl.PlotPanel(
                    title=f"{what} vs requirement",
                    config=fl.PlotConfig(paths=fraction, min_y_value=0.0, max_y_value=1.0),
                )
            ),
            fl.SplitItem(content=fl.PlotPanel(title="lambda", config=fl.PlotConfig(paths=lam))),
        ],
    )
    scene = fl.ThreeDeePanel(
        title="acrl scene", config=fl.ThreeDeeConfig(fixed_frame=frame, follow_tf=frame)
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[
                fl.SplitItem(proportion=3, content=scene),
                fl.SplitItem(proportion=2, content=plots),
            ],
        )
    )


def main(argv: list[str] | None = None) -> None:
    """``python -m acrl_sim.live_view --layout FILE [--task-config T]``: write the layout (a
    task of the task API's: ``python -m acrl_sim.task_live_view``)."""
    import argparse
    import sys
    from pathlib import Path

    from acrl_sim.world import ConfigError, load_task_config

    ap = argparse.ArgumentParser(description="Write the Foxglove layout for a task.")
    ap.add_argument("--layout", required=True, help="layout JSON to write")
    ap.add_argument("--task-config", default=None)
    args = ap.parse_args(argv)
    try:
        task = load_task_config(args.task_config)
    except ConfigError as exc:
        sys.exit(f"live_view: error: {exc}")
    Path(args.layout).write_text(layout_json(task))
    print(f"layout for regions {', '.join(task.region_names)}: {args.layout}")


def layout_json(task: TaskConfig) -> str:
    """The layout as the app imports it (indented, one trailing newline)."""
    return layout_text(layout(task))


def layout_text(lay) -> str:
    """A ``foxglove.layouts.Layout`` as the app imports it (indented, one trailing newline)."""
    import json

    return json.dumps(json.loads(lay.to_json()), indent=2) + "\n"


if __name__ == "__main__":
    main()
