"""The bag schema of acrl, and writing and reading it with ``rosbags`` (no rclpy needed).

A bag is a standard rosbag2 folder (``metadata.yaml`` + MCAP by default, sqlite3 as an option)
holding the graph's topics as they are on the wire (CDR, the Jazzy message definitions stored):

===========================  ============================  =================================
topic                        type                          one message per step t
===========================  ============================  =================================
``/acrl/constraint_rewards`` acrl_interfaces/msg/StepValues r(s_t)
``/acrl/pose``               geometry_msgs/msg/PoseStamped s_t, stamp = t * step_period
``/clock``                   rosgraph_msgs/msg/Clock       t * step_period
``/acrl/lambda``             acrl_interfaces/msg/StepValues lambda in force at step t
``/acrl/action``             geometry_msgs/msg/Vector3Stamped a_t (unit), stamp = the pose's
===========================  ============================  =================================

Poses and actions: the k-th message of the topic, in log-time order, belongs to global step k
(the lock-step contract), and the k-th action carries the stamp of the k-th pose. The
per-region values carry their run and step (see :mod:`acrl_sim.interfaces`) and are placed by
them: the i-th run identity to appear is the bag's i-th run, a re-sent copy is read once, and a
copy with other values, a step outside its run or a step without its message fails the read
naming the topic and the step. A bag holds them with an empty ``tag`` (a recording's are
emptied), so it is the same under any graph key; bags written before StepValues had that
field store the definition without it and read the same. Bags written before
``acrl_interfaces`` hold them as ``std_msgs/msg/Float64MultiArray``, ``data = [run, step,
values]``, or the values alone
(``data_offset = 0``, placed by rank); they read as the typed bag of the same steps. The reader
takes the steps from that alone, so a bag of ``ros2 bag record`` (wall-clock receive times, a
step's messages in any order, extra topics, other QoS) reads like one of ours. Ours log at ``k
* step_period + rank`` nanoseconds, rank 0..4 in the order above, so log time is sim time.
**Runs** (episodes) are delimited by the pose stamp: a run starts where a pose is stamped at
step 0. Every MCAP chunk written here carries the CRC-32 of its records (rosbags leaves 0), and
a chunk that fails it fails the read. A transition (s, lambda, a, r, s') is read back as step
k's pose, lambda, action and rewards, and the next step's pose in the same run (the last step
of a run has ``done=True``).
"""

from acrl_sim.bag.codecs import COMPRESSIONS, DEFAULT_COMPRESSION
from acrl_sim.bag.read import Transitions, read_bag
from acrl_sim.bag.schema import (
    ACTION_TOPIC,
    AUTHENTICATED_KEY,
    CLOCK_TOPIC,
    DEFAULT_STEP_PERIOD_NS,
    LAMBDA_TOPIC,
    POSE_TOPIC,
    PROVENANCE_SIDECAR,
    REWARDS_TOPIC,
    SCHEMA,
    STEP_QOS,
    STORAGES,
    TYPESTORE,
    BagError,
    log_time,
    stamp_step,
    write_provenance_sidecar,
)
from acrl_sim.bag.write import BagWriter, StepEncoder, merge_bags

__all__ = [
    "ACTION_TOPIC",
    "AUTHENTICATED_KEY",
    "CLOCK_TOPIC",
    "COMPRESSIONS",
    "DEFAULT_COMPRESSION",
    "DEFAULT_STEP_PERIOD_NS",
    "LAMBDA_TOPIC",
    "POSE_TOPIC",
    "PROVENANCE_SIDECAR",
    "REWARDS_TOPIC",
    "SCHEMA",
    "STEP_QOS",
    "STORAGES",
    "TYPESTORE",
    "BagError",
    "BagWriter",
    "StepEncoder",
    "Transitions",
    "log_time",
    "merge_bags",
    "read_bag",
    "stamp_step",
    "write_provenance_sidecar",
]
