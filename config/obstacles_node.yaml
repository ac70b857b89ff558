# obstacles_node parameters (ballbot_obstacles/obstacles_node.py). Units: s, m, Hz.
# The node loads this file by itself. scenario_file has no default:
#   obstacles_node --ros-args -p scenario_file:=config/scenarios/NAME.yaml
obstacles_node:
  ros__parameters:
    publish_rate: 50.0            # Hz; grid t_k = k * round(1e9 / rate) ns of sim time, driven by /clock
    prediction_horizon: 2.0       # s covered by each obstacle_predictions LINE_STRIP
    prediction_points: 11         # points per LINE_STRIP
    marker_height: 0.1            # m, scale.z of the cylinders (display only)
    frame_id: odom
    include_scenario_obstacles: true
    position_noise_std: 0.0       # m per axis, Gaussian; 0 = the scenario's obstacle_noise_std
    noise_seed: 0                 # noise at t depends only on (seed, t): reproducible
    use_estimator: false          # least-squares positions/velocities instead of the true velocity
    estimator_window: 1.0         # s of samples in the sliding window
    estimator_max_samples: 50     # at most this many samples in the window
    estimator_sigma: 0.0          # m, known noise for the standard errors; 0 = from residuals
    tracked_odometry_topics: []   # nav_msgs/Odometry topics of other robots, e.g. [/robot2/ballbot/ground_truth/odom]
    tracked_radii: []             # m, one per tracked topic
    tracked_timeout: 1.0          # s of sim time without odometry before a tracked robot is dropped
    tracked_id_offset: 1000       # marker id of the first tracked robot
    tracked_twist_in_child_frame: true    # nav_msgs/Odometry: the twist is in child_frame_id (ours and Nav2's); false for a stack that sends it in odom
    tracked_velocity_scale: 1.0   # [0, 1] on tracked robots' broadcast velocity; 0 = static at the latest pose (the orchestrator sets 0 for robots that avoid each other)
    diagnostics_period: 1.0       # s of sim time between /diagnostics messages
