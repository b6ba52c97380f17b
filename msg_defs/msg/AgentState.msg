# One disc-shaped agent (the robot or a human) at one simulation step.
# Positions and velocities are in the world frame `map` (REP-105), SI units; z components are 0.

# Agent index within the episode: 0 is the robot, humans are 1..N in the order of CrowdState.humans.
int32 id

# Centre of the disc (m).
geometry_msgs/Point position

# Velocity held before the step (m/s), world frame.
geometry_msgs/Vector3 velocity

# Disc radius (m).
float64 radius

# Preferred speed (m/s); 0 when unknown (humans, unless the simulator exposes it).
float64 v_pref

# Heading (rad, counter-clockwise from the map x axis); 0 for agents without a heading (holonomic).
float64 theta

# Goal position (m). All zeros when unknown (e.g. humans seen by a sensor); never NaN.
geometry_msgs/Point goal
