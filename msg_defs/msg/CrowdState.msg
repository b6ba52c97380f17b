# The full state of one crowd-navigation episode at one step, before the robot acts.
# header.stamp is simulation time; header.frame_id is "map".
# Step t carries the state before action t; an episode of T steps has T+1 states, the last with step = T.
std_msgs/Header header

# Running episode number within the bag or simulator session.
uint32 episode_id

# Step index within the episode, 0 at reset.
uint32 step

# Seed of the episode's case (CrowdNav: phase offset + case index).
int64 seed

AgentState robot

# Humans in a fixed order for the whole episode; AgentState.id = index + 1.
AgentState[] humans
