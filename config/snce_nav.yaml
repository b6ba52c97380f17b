# Parameters of the snce_nav graph: sim_node, policy_node, recorder_node.
# Used by launch/snce_nav.launch.py (ROS 2 installs) and by `snce-nav-graph` (pip installs).
# Every value equals the default in the code (snce_nav/sim/config.py SimConfig, snce_nav/ros/params.py);
# tests/test_ros_params.py keeps them equal. Floats must stay floats (0.0, not 0) for other ROS tools.
# Precedence (docs/ros.md, snce_nav/ros/params.py): later --params-file over earlier, within a file a node's
# own section over /**, -p over every file. A name a node does not know is an error (exit 2).
/**:
  ros__parameters:
    # --- the simulator (SimConfig; CrowdNav's env.config), read by all three nodes ---
    dt: 0.25                          # s per step
    time_limit: 25.0                  # s
    human_num: 5
    scenario: circle_crossing         # circle_crossing | square_crossing
    circle_radius: 4.0                # m
    square_width: 10.0                # m
    human_radius: 0.3                 # m
    human_v_pref: 1.0                 # m/s
    randomize_attributes: false       # humans' v_pref ~ U[0.5, 1.5], radius ~ U[0.3, 0.5]
    robot_radius: 0.3                 # m
    robot_v_pref: 1.0                 # m/s
    robot_visible: false              # humans react to the robot
    kinematics: holonomic             # holonomic | unicycle
    rotation_limit: 0.7853981633974483  # rad per step (unicycle)
    discomfort_dist: 0.2              # m
    discomfort_penalty_factor: 0.5
    success_reward: 1.0
    collision_penalty: -0.25
    gamma: 0.9                        # discount of the reported return, gamma^(t * dt * v_pref)
    reward: crowdnav                  # crowdnav | dense (the Social-NCE paper's, for RL; docs/rainbow.md)
    dense_alpha: 0.08                 # dense reward: weight of the progress towards the goal
    orca_neighbor_dist: 10.0          # the humans' ORCA
    orca_max_neighbors: 10
    orca_time_horizon: 5.0
    orca_time_horizon_obst: 5.0
    human_safety_space: 0.0

/**/sim_node:
  ros__parameters:
    mode: lockstep                    # lockstep (one dt per command) | realtime (1/dt wall-clock timer)
    phase: test                       # case set: train | val | test
    seed_offset: -1                   # first case seed; -1: CrowdNav's (val 0, test 1000, train 2000)
    auto_reset: true                  # run the phase's cases one after another by itself
    episodes: 0                       # with auto_reset: stop after this many (0: no limit)
    enable_stamped_cmd_vel: false     # cmd_vel is TwistStamped (Nav2's name for the switch)
    cmd_timeout: 0.5                  # s (realtime): older commands are stale -> zero velocity
    reply_timeout: 0.5                # s (lockstep): an unanswered state goes out again after this
    abort_after: 10.0                 # s (lockstep): no step for this long ends the episode ABORTED
    wait_for_policy: true             # lockstep: first state once the policy's subscription matched
    min_subscribers: 1                # start an episode once crowd/state has this many subscribers
    publish_odom: true                # odom (nav_msgs/Odometry) and goal_pose (PoseStamped)
    publish_clock: true               # /clock
    base_frame: base_link
    state_qos_depth: 1000             # crowd/state: reliable, KEEP_LAST 1000
    markers_rate: 10.0                # Hz: crowd/markers (visualization_msgs/MarkerArray); 0: none
    interface: crowd_state            # crowd_state | standard (people on PoseArray, body-frame cmd_vel)
    global_frame: odom                # frame of odom's pose, goal_pose, people
    people_noise: 0.0                 # m: Gaussian noise on published people positions
    people_range: 0.0                 # m: people beyond this are not published (0: no limit)
    people_dropout: 0.0               # probability a person is left out of one message
    people_seed: 0

/**/policy_node:
  ros__parameters:
    use_sim_time: true                # node clock = /clock (staleness works without it too)
    policy: bc-snce                   # see `snce-nav policies` (the shipped Social-NCE policy)
    checkpoint: ""                    # "" = the policy's shipped weights
    enable_stamped_cmd_vel: false
    stale_after: 0.0                  # s (sim time behind the newest; wall time without states); 0: 2 * dt; < 0: off
    latency_log_period: 10.0          # s between decision-latency log lines
    stats_file: ""                    # JSON with the latency figures at shutdown ("" = none)
    autostart: true                   # configure + activate at start-up (false: lifecycle services)
    max_speed: 20.0                   # m/s; states with faster agents are refused (zero velocity)
    max_v_pref: 10.0                  # m/s; states with a larger v_pref are refused
    max_position: 1000.0              # m; states with a coordinate beyond +-this are refused
    max_radius: 10.0                  # m; states with a larger radius are refused
    interface: crowd_state            # crowd_state (sim_node's CrowdState) | standard (odom, goal_pose, people)
    global_frame: odom                # odom / goal_pose / plan / people must be in this frame
    base_frame: base_link             # frame_id of TwistStamped commands
    control_rate: 10.0                # Hz (standard); 0: one command per odom message
    people_type: pose_array           # pose_array | people (people_msgs/People)
    person_radius: 0.3                # m
    people_velocity_alpha: 1.0        # PoseArray velocity filter weight (1: the last displacement)
    people_gate: 1.0                  # m: tracking gate of the velocity filter
    plan_lookahead: 2.0               # m along plan to the policy's goal
    goal_tolerance: 0.3               # m: zero command within this of the goal
    input_timeout: 0.5                # s: stale inputs give a zero command
    max_linear_speed: 0.0             # m/s (0: v_pref)
    max_angular_speed: 0.0            # rad/s (0: rotation_limit / dt, unicycle)
    max_linear_accel: 0.0             # m/s^2 (0: none)
    max_angular_accel: 0.0            # rad/s^2 (0: none)
    action_noise: 0.0                 # exploration noise U(-x, x) per axis; clean command on expert/cmd_vel
    noise_seed: 0                     # per-episode noise stream seeded with (noise_seed, case seed)

/**/recorder_node:
  ros__parameters:
    use_sim_time: true
    bag: ""                           # bag directory to create ("" = bags/crowd_<date>_<time>)
    state_topic: crowd/state
    status_topic: episode/status
    qos_depth: 10000                  # reliable, KEEP_LAST 10000
    policy: ""                        # noted in the bag's metadata
    action_noise: 0.0                 # the policy's exploration noise, noted in the bag's metadata
    noise_seed: 0
