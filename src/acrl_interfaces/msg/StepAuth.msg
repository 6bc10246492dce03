# The authentication tag of one message of a step topic, sent on the topic's companion
# "<topic>/auth" just before the message (acrl_sim.auth): HMAC-SHA256 with the graph's key over
# the message's serialized bytes, its topic, its run and its step.

# stamp: the stamp of the message it authenticates (the step's sim time); frame_id: empty.
std_msgs/Header header

# The run the message belongs to (the sim's random run identity).
uint64 run

# 32 bytes.
uint8[] tag
