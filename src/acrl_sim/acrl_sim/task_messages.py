"""How a task's state and action travel on the graph: message types, topics and codecs.

A task names the message types of its state and its action (``Task.state_message``,
``Task.action_message``); this module owns their encoding. Standard messages are used where
other software reads them:

==============================  ===========================================================
``nav_msgs/Odometry``           state (x, y, theta): ``pose.pose.position`` and the yaw
                                quaternion; ``twist.twist`` the command applied last; frame
                                ``odom``, child ``base_link``; default topic ``/odom``
``geometry_msgs/TwistStamped``  action (v, omega): ``twist.linear.x``, ``twist.angular.z``;
                                default topic ``/cmd_vel``
``geometry_msgs/Twist``         the same action without a header: it carries no step, so a
                                graph with it runs ``fixed_rate`` only
``acrl_interfaces/StepValues``  any other state or action: the run, the step, the task's
                                state (action) names and one value per name (topics
                                ``/acrl/state``, ``/acrl/command``)
``std_msgs/Float64MultiArray``  a task that names it: ``data = [run, step, values...]``,
                                ``layout.data_offset = 2``, label ``state:<names>``
==============================  ===========================================================

Every stamped message carries its step in ``header.stamp`` (``step * step_period``), as the
thesis graph's poses and actions do; the constraint rewards and lambda are the thesis graph's
``StepValues`` (:mod:`acrl_sim.interfaces`). For a task, the rewards array of step t holds the
rewards of the transition from step t to t + 1 and is published with the state of step t + 1;
the dual updater answers it with lambda_{t+1}, and lambda_0 = 0 needs no message.
"""

from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import Twist, TwistStamped
from nav_msgs.msg import Odometry
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from acrl_sim import interfaces as itf
from acrl_sim.tasks.api import Task

ODOM_FRAME, BASE_FRAME = "odom", "base_link"
TYPES = {
    "nav_msgs/Odometry": Odometry,
    "geometry_msgs/TwistStamped": TwistStamped,
    "geometry_msgs/Twist": Twist,
    "std_msgs/Float64MultiArray": Float64MultiArray,
    "acrl_interfaces/StepValues": itf.StepValues,
}
DEFAULT_TOPICS = {
    "nav_msgs/Odometry": "/odom",
    "geometry_msgs/TwistStamped": "/cmd_vel",
    "geometry_msgs/Twist": "/cmd_vel",
}


def message_type(name: str):
    if name not in TYPES:
        raise ValueError(f"message type {name}: the task graph knows {', '.join(TYPES)}")
    return TYPES[name]


#: the type of a state or action no standard message of :data:`TYPES` carries
GENERIC = "acrl_interfaces/StepValues"


def state_type(task: Task) -> str:
    return task.state_message if task.state_message in TYPES else GENERIC


def action_type(task: Task) -> str:
    return task.action_message if task.action_message in TYPES else GENERIC


def default_topics(task: Task) -> tuple[str, str]:
    """The state's and the action's topic when no parameter names them."""
    return (
        DEFAULT_TOPICS.get(state_type(task), "/acrl/state"),
        DEFAULT_TOPICS.get(action_type(task), "/acrl/command"),
    )


def _array(values, run: int, step: int, label: str) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=label, size=len(values), stride=len(values))]
    msg.layout.data_offset = itf.ARRAY_HEADER
    msg.data = [float(run), float(step), *(float(v) for v in values)]
    return msg


def make_state(
    task: Task,
    state: np.ndarray,
    step: int,
    period_ns: int,
    run: int,
    command: np.ndarray | None = None,
):
    """The state message of ``step``."""
    kind = state_type(task)
    if kind == "nav_msgs/Odometry":
        msg = Odometry()
        msg.header.stamp = itf.step_stamp(step, period_ns)
        msg.header.frame_id, msg.child_frame_id = ODOM_FRAME, BASE_FRAME
        msg.pose.pose.position.x, msg.pose.pose.position.y = float(state[0]), float(state[1])
        msg.pose.pose.orientation.z = math.sin(float(state[2]) / 2.0)
        msg.pose.pose.orientation.w = math.cos(float(state[2]) / 2.0)
        if command is not None:
            msg.twist.twist.linear.x, msg.twist.twist.angular.z = map(float, command[:2])
        return msg
    if kind == GENERIC:
        return itf.make_values(state, task.state_names, run, step, period_ns)
    return _array(state, run, step, "state:" + ",".join(task.state_names))


def read_state(task: Task, msg, period_ns: int) -> tuple[int, np.ndarray]:
    """Step and state of a state message; :class:`~acrl_sim.interfaces.BadMessage` if broken."""
    if state_type(task) == "nav_msgs/Odometry":
        step = itf.read_step(msg.header.stamp, period_ns)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        s = np.array([p.x, p.y, 2.0 * math.atan2(q.z, q.w)])
        if not np.isfinite(s).all() or not math.isclose(q.z * q.z + q.w * q.w, 1.0, abs_tol=1e-6):
            raise itf.BadMessage(f"odometry: not a planar pose ({p.x}, {p.y}, {q.z}, {q.w})")
        s[2] = math.atan2(math.sin(s[2]), math.cos(s[2]))
        return step, s
    if state_type(task) == GENERIC:
        arr = itf.read_values(msg, task.state_names, "state", period_ns)
    else:
        arr = itf.read_array(msg, task.state_dim, "state")
    return arr.step, np.array(arr.values)


def make_action(task: Task, action: np.ndarray, step: int, period_ns: int, run: int = 0):
    kind = action_type(task)
    if kind in ("geometry_msgs/TwistStamped", "geometry_msgs/Twist"):
        twist = Twist()
        twist.linear.x, twist.angular.z = float(action[0]), float(action[1])
        if kind == "geometry_msgs/Twist":
            return twist
        msg = TwistStamped()
        msg.header.stamp = itf.step_stamp(step, period_ns)
        msg.header.frame_id = BASE_FRAME
        msg.twist = twist
        return msg
    if kind == GENERIC:
        return itf.make_values(action, task.action_names, run, step, period_ns)
    return _array(action, run, step, "action:" + ",".join(task.action_names))


def read_action(task: Task, msg, period_ns: int) -> tuple[int | None, np.ndarray]:
    """Step (None for an unstamped Twist) and action; refused if outside the action box."""
    kind = action_type(task)
    if kind == "geometry_msgs/Twist":
        step, a = None, np.array([msg.linear.x, msg.angular.z])
    elif kind == "geometry_msgs/TwistStamped":
        step = itf.read_step(msg.header.stamp, period_ns)
        a = np.array([msg.twist.linear.x, msg.twist.angular.z])
    else:
        if kind == GENERIC:
            arr = itf.read_values(msg, task.action_names, "action", period_ns)
        else:
            arr = itf.read_array(msg, task.action_dim, "action")
        step, a = arr.step, np.array(arr.values)
    if not np.isfinite(a).all():
        raise itf.BadMessage(f"action: non-finite {a.tolist()}")
    if (a < task.action_low - 1e-9).any() or (a > task.action_high + 1e-9).any():
        raise itf.BadMessage(
            f"action {a.tolist()} outside [{task.action_low.tolist()}, {task.action_high.tolist()}]"
        )
    return step, a
