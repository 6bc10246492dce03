# The per-region values of one lock-step step of a run: the constraint rewards r_i(s_t), which
# the sim sends with the state of step t, or the multipliers lambda, which the dual updater
# sends in answer (lambda_0 and lambda_1 answer step 0; lambda_{t+1} answers step t).

# stamp: the sim time of the step (step * step_period); frame_id: empty.
std_msgs/Header header

# The run: a random identity the sim draws when it starts. A new run starts at step 0.
uint64 run

# The step within the run that the values belong to.
uint64 step

# The task's region (constraint) names, in the task config's order: names[i] names values[i].
string[] names
float64[] values

# The message's authentication tag (acrl_sim.auth): HMAC-SHA256 with the graph's key over the
# message's serialized bytes up to this field, its topic, its run and its stamp; 32 bytes. Empty
# on a graph with authentication off, and in bags (the recorder keeps the bag free of keys).
uint8[] tag
