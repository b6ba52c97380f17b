# Progress or result of one episode; published once with a final outcome when the episode ends.
# header.stamp is simulation time; header.frame_id is "map".
std_msgs/Header header

uint8 RUNNING=0
uint8 SUCCESS=1
uint8 COLLISION=2
uint8 TIMEOUT=3
# The graph ended the episode: the policy stopped answering (sim_node's abort_after).
uint8 ABORTED=4

uint32 episode_id
int64 seed

# "train", "val" or "test".
string phase

# One of the constants above.
uint8 outcome

# Simulation time since reset (s).
float64 time

# CrowdNav's discounted return, sum_t gamma^(t * dt * v_pref) * r_t.
float64 discounted_return

# Smallest body-to-body distance between robot and any human so far (m); negative means overlap,
# +inf when there are no humans.
float64 min_separation

# Steps taken so far.
uint32 steps
