"""The graph's topic names and the step topics' QoS settings, defined once and free of rclpy
and rosbags: :mod:`acrl_sim.interfaces` builds its rclpy profiles from them and
:mod:`acrl_sim.bag` the QoS it stores with each connection, so a bag offers what the graph's
writers offer."""

POSE_TOPIC = "/acrl/pose"
CONSTRAINT_REWARDS_TOPIC = "/acrl/constraint_rewards"
LAMBDA_TOPIC = "/acrl/lambda"
ACTION_TOPIC = "/acrl/action"
CLOCK_TOPIC = "/clock"
DIAGNOSTICS_TOPIC = "/diagnostics"
POLICY_INFO_TOPIC = "/acrl/policy_info"
#: no data: its readers say that a follower hears every writer (:mod:`acrl_sim.start_gate`)
READY_TOPIC = "/acrl/ready"
#: For RViz / Foxglove (fixed frame ``map``, z = 0): the regions (transient-local, published
#: once), the agent as a marker and its recent path (at ``viz_rate_hz``, off the step loop).
REGIONS_TOPIC = "/acrl/regions"
AGENT_MARKER_TOPIC = "/acrl/agent_marker"
PATH_TOPIC = "/acrl/path"
FRAME_ID = "map"

#: The step topics' writers are reliable, transient-local and keep-all (why:
#: :data:`acrl_sim.interfaces.STEP_QOS`; /clock shares it). Their history holds this many
#: samples, Fast DDS's default resource limit: what a reader has not acknowledged yet, and,
#: for a reader that joins late, the last steps sent.
STEP_WRITER_HISTORY = 5000
