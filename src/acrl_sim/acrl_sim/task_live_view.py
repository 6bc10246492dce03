"""The live view of a task's run for the Foxglove app, without rclpy: what ``foxglove_bridge``
serves with ``task:=NAME`` (a task of :mod:`acrl_sim.tasks`).

:class:`TaskLiveView` follows the task graph's messages and turns them into the payloads of the
bridge's channels, each with the step it belongs to:

=========================  =========================================================
channel                    payload
=========================  =========================================================
``/acrl/state``            ``{"step", <state name>: value, ...}``: s_t
``/acrl/command``          ``{"step", <action name>: value, ...}``: a_t
``/acrl/lambda``           ``{"step", <requirement>: lambda_t, ...}``
``/acrl/requirements``     ``{"step", "from_step", <requirement>: running average of
                           r_i, ..., "requirement": {<name>: c_i}, "met": {<name>:
                           bool}}``: the average over the transitions from_step..step
                           of the rewards the sim published (array of step t: the
                           transition t -> t + 1)
``/acrl/scene``            ``foxglove.SceneUpdate`` of the task's top view (when it has
                           one): the arena, its discs (regions, hazards in red), a
                           route, the robot (an arrow along its heading) and its path
=========================  =========================================================

The running averages count from the first rewards of the run the view has seen: from_step 0
when it saw the run from its start; rewards that skip steps restart the count
(``reward_gaps``), a repeated step is ignored (``repeated_rewards``), an older one dropped
(``dropped_stale_rewards``). A state of step 0 starts a new run (the path is cleared).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np

from acrl_sim.interfaces import REGION_COLORS
from acrl_sim.live_view import json_schema, labelled_disc, layout_text, plot_layout
from acrl_sim.tasks.api import Task

#: the scene's frame: the task's state is in its odometry frame
FRAME_ID = "odom"


class TaskLiveView:
    """The run on view; ``on_*`` return the payload to serve (or None: nothing)."""

    def __init__(self, task: Task, step_period_ns: int, path_length: int = 200) -> None:
        self.task, self.period_ns = task, step_period_ns
        self.view = task.top_view()
        self.names = list(task.constraint_names)
        self.path: deque[tuple[float, float]] = deque(maxlen=max(1, path_length))
        self.state: np.ndarray | None = None
        self.state_step: int | None = None
        self.reward_step: int | None = None  #: the step of the latest rewards counted
        self.from_step = 0
        self.sums = np.zeros(task.num_constraints)
        self.counters = {
            "run_starts": 0,
            "reward_gaps": 0,
            "repeated_rewards": 0,
            "dropped_stale_rewards": 0,
        }
        self.event: str | None = None  #: the counter the last rewards moved, if any

    def schemas(self) -> dict[str, dict[str, Any]]:
        num, step = {"type": "number"}, {"step": {"type": "integer"}}
        per = {n: num for n in self.names}
        return {
            "state": json_schema({**step, **{n: num for n in self.task.state_names}}),
            "command": json_schema({**step, **{n: num for n in self.task.action_names}}),
            "lambda": json_schema({**step, **per}),
            "requirements": json_schema(
                {
                    **step,
                    "from_step": {"type": "integer"},
                    **per,
                    "requirement": json_schema(per),
                    "met": json_schema({n: {"type": "boolean"} for n in self.names}),
                }
            ),
        }

    def log_time(self, step: int) -> int:
        """The sim time of ``step`` in ns: the Foxglove timeline runs on the graph's clock."""
        return step * self.period_ns

    def on_state(self, step: int, state: np.ndarray) -> dict:
        if step == 0 and self.state_step != 0:
            self.counters["run_starts"] += 1
            self.path.clear()
        self.state, self.state_step = np.asarray(state, dtype=np.float64), step
        if self.view is not None:
            self.path.append((float(state[self.view.x]), float(state[self.view.y])))
        return {"step": step, **dict(zip(self.task.state_names, map(float, state), strict=True))}

    def on_command(self, step: int, action: np.ndarray) -> dict:
        return {"step": step, **dict(zip(self.task.action_names, map(float, action), strict=True))}

    def on_lambda(self, step: int, values: list[float]) -> dict:
        return {"step": step, **dict(zip(self.names, map(float, values), strict=True))}

    def on_rewards(self, step: int, values: list[float]) -> dict | None:
        """The running averages after the rewards of transition ``step`` (None: not counted)."""
        self.event = None
        last = self.reward_step
        if last is not None and step == last:
            return self._count("repeated_rewards")
        if last is not None and 0 < step < last:
            return self._count("dropped_stale_rewards")
        if step == 0 or last is None:
            self._restart(step)
        elif step > last + 1:
            self._count("reward_gaps")
            self._restart(step)
        self.sums += np.asarray(values, dtype=np.float64)
        self.reward_step = step
        n = step - self.from_step + 1
        avg = {name: float(self.sums[i]) / n for i, name in enumerate(self.names)}
        req = dict(zip(self.names, map(float, self.task.requirements), strict=True))
        return {
            "step": step,
            "from_step": self.from_step,
            **avg,
            "requirement": req,
            "met": {name: avg[name] >= req[name] for name in self.names},
        }

    def _count(self, event: str) -> None:
        self.counters[event] += 1
        self.event = event

    def _restart(self, step: int) -> None:
        self.from_step = step
        self.sums[:] = 0.0

    def averages(self) -> dict[str, float]:
        n = (self.reward_step - self.from_step + 1) if self.reward_step is not None else 0
        return {name: float(self.sums[i]) / n for i, name in enumerate(self.names)} if n else {}

    def scene(self):
        """A ``foxglove.SceneUpdate`` of the top view (None: the task has none)."""
        if self.view is None:
            return None
        from foxglove.messages import (
            ArrowPrimitive,
            Color,
            LinePrimitive,
            Point3,
            Pose,
            Quaternion,
            SceneEntity,
            SceneUpdate,
            Timestamp,
            Vector3,
        )

        ns = self.log_time(self.state_step or 0)
        stamp = Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)

        def pose(x: float, y: float, z: float = 0.0, yaw: float = 0.0) -> Pose:
            q = Quaternion(z=math.sin(yaw / 2.0), w=math.cos(yaw / 2.0))
            return Pose(position=Vector3(x=x, y=y, z=z), orientation=q)

        def entity(eid: str, **prims) -> SceneEntity:
            return SceneEntity(timestamp=stamp, frame_id=FRAME_ID, id=eid, **prims)

        def line(points, color: Color, thickness: float = 0.05) -> LinePrimitive:
            pts = [Point3(x=float(x), y=float(y), z=0.05) for x, y in points]
            return LinePrimitive(pose=pose(0, 0), thickness=thickness, points=pts, color=color)

        x0, x1, y0, y1 = self.view.extent
        grey = Color(r=0.5, g=0.5, b=0.5, a=1.0)
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
        entities = [entity("bounds", lines=[line(corners, grey)])]
        if self.view.path:
            route = [*self.view.path, self.view.path[0]]
            entities.append(entity("route", lines=[line(route, Color(r=0.4, g=0.6, b=0.4, a=0.8))]))
        avg = self.averages()
        regions = iter(REGION_COLORS[1:])
        for d in self.view.discs:
            rgb = REGION_COLORS[0] if d.kind == "hazard" else next(regions, (0.2, 0.7, 0.2))
            label = d.name + "".join(f"  {n} {v:.3f}" for n, v in avg.items() if n == d.name)
            entities.append(
                labelled_disc(f"disc/{d.name}", FRAME_ID, stamp, d.center, d.radius, rgb, label)
            )
        if self.state is not None and self.path:
            x, y = self.path[-1]
            yaw = float(self.state[self.view.heading]) if self.view.heading is not None else 0.0
            dark = Color(r=0.1, g=0.1, b=0.1, a=1.0)
            arrow = ArrowPrimitive(
                pose=pose(x, y, 0.1, yaw),
                shaft_length=0.35,
                shaft_diameter=0.08,
                head_length=0.2,
                head_diameter=0.2,
                color=dark,
            )
            path = line(self.path, Color(r=0.1, g=0.1, b=0.1, a=0.6), 0.03)
            entities.append(entity("robot", arrows=[arrow], lines=[path]))
        return SceneUpdate(entities=entities)


def layout(task: Task):
    """A Foxglove layout for the bridge's task channels: the scene beside plots of each
    requirement's running average against c_i, and of lambda."""
    return plot_layout(task.constraint_names, "/acrl/requirements", "running average", FRAME_ID)


def main(argv: list[str] | None = None) -> None:
    """``python -m acrl_sim.task_live_view --task NAME --layout FILE [--task-config T]``:
    write the Foxglove layout for ``foxglove_bridge task:=NAME``."""
    import argparse
    import sys
    from pathlib import Path

    from acrl_sim.tasks.api import TaskError
    from acrl_sim.tasks.registry import load_task

    ap = argparse.ArgumentParser(description="Write the Foxglove layout for a task's bridge.")
    ap.add_argument("--task", required=True, help="NAME or module:Class")
    ap.add_argument("--task-config", default=None)
    ap.add_argument("--layout", required=True, help="layout JSON to write")
    args = ap.parse_args(argv)
    try:
        task = load_task(args.task, args.task_config)
    except TaskError as exc:
        sys.exit(f"task_live_view: error: {exc}")
    Path(args.layout).write_text(layout_text(layout(task)))
    print(f"layout for {task.name}'s {', '.join(task.constraint_names)}: {args.layout}")


if __name__ == "__main__":
    main()
