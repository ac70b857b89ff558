# nmpc_node parameters (ballbot_control/nmpc_node.py). Units: Hz, s, m, N m, deg.
# The plant model and control_rate come from config/model.yaml; the node loads both files by
# itself (--ros-args --params-file FILE overrides them).
nmpc_node:
  ros__parameters:
    mode: lockstep              # lockstep: wait for the obstacles of t_k | realtime: no waiting
    obstacle_timeout: 0.5       # wall s to wait (lockstep) for the obstacle message of t_k
    time_budget: 0.012          # wall s; a later solve uses the fallback (realtime mode only):
                                # 20 ms period - command_delay - margin for the transport
    diagnostics_period: 1.0     # s of sim time between /diagnostics messages
    latency_compensation: true  # realtime: predict the estimate forward by the expected delay
    command_delay: 0.004        # wall s, best-case estimate->plant transport (realtime)
    stale_after: 0.05           # wall s of extra lag after which an estimate is answered by the
                                # fallback without a solve (realtime: catch up after a slow step)
    estimate_timeout: 0.1       # s of sim time an estimate may lag /clock (realtime) before the
                                # LQR fallback answers it: a stale estimate is never planned on
    obstacle_loss_timeout: 0.1  # s of sim time between an estimate and the newest obstacles (realtime) -> brake_and_hold;
                                # lockstep: one obstacle_timeout without the message of t_k
    max_future: 1.0             # s; estimates/obstacles stamped further past /clock are dropped
    frame_id: odom              # frame of the predicted path
    nmpc:
      horizon: 1.0              # s, prediction horizon T (Table 1: 0.5 s; 1.0 s measured
                                # needed to brake within the speed limit, docs/SAFETY.md)
      step: 0.1                 # s, shooting interval (N = horizon / step = 10)
      short_first_interval: true  # the first interval is one control period (constraints hold where
                                # the command takes the robot before the next solve; docs/SAFETY.md)
      solver: sqp_rti           # sqp_rti (real-time iterations) | ipopt (the reference)
      qp_solver: hpipm          # QP of the RTI: hpipm (stage-wise, fastest measured) | piqp | osqp | qpoases | ...
      hpipm_mode: speed_abs     # hpipm's preset: speed_abs | speed | balance | robust (fastest first)
      sqp_iterations: 1         # Gauss-Newton SQP iterations per control step
      initial_sqp_iterations: 30  # on the first step (cold start)
      max_iter: 200             # IPOPT iterations
      compile: true             # compile the RTI's stage function to C (cached in ~/.cache/ballbot)
      weights_q: [1.0, 1.0, 1.0, 1.0, 1.0]      # Table 1's Q = I5 on q - q_r
      weights_qdot: [0.1, 0.1, 1.0, 1.0, 0.1]   # on q_dot - q_dot_r; tilt rates 1.0: damping for a plant off the model (docs/SAFETY.md)
      weights_u: [0.1, 0.1, 0.1]                # input effort (Table 1 gives none)
      torque_rate_weight: 0.02  # on |u_0 - last command|^2: damps step-to-step torque chatter (docs/SAFETY.md)
      torque_limit: 5.0         # N m per wheel (below the sim's 10 N m saturation)
      tilt_limit_deg: 15.0      # |phi_x|, |phi_y| over the horizon
      speed_limit: 1.0          # m/s, ball speed over the horizon (soft rows; inscribed octagon)
      speed_margin: 0.2         # m/s; the plan keeps speed_limit - this, half at the first node (the closed loop's ripple, docs/SAFETY.md)
      body_rate_limit: 5.0      # rad/s, |tilt rates| and |yaw rate| over the horizon (soft rows; 0: none; docs/SAFETY.md)
      use_reference_governor: true  # a goal inside an obstacle becomes a stop point before it
      stop_distance: 0.1        # m outside the obstacle's safety radius (the governor's stop point)
      closed_gaps: true         # also stop before a gap too narrow for the robot's body on the path
      disturbance_decay: 0.05   # s; d_hat's weight exp(-t / this) over the horizon (0: held; docs/SAFETY.md)
      disturbance_filter: 0.05  # s; low-pass of d_hat between control steps (0: raw; docs/SAFETY.md)
      preparation: true         # prepare each QP one period ahead; the estimate waits for the QP alone (docs/PERFORMANCE.md)
      preparation_reference_tolerance: 0.01  # m, m/s; a larger reference change since then solves the step whole
      preparation_time_tolerance: 0.005      # s; real time: largest gap to the prepared instant
      preparation_state_tolerance: 0.15      # m, rad, m/s, rad/s; a larger estimate - prediction gap solves the step whole
      preparation_disturbance_tolerance: 1.0 # m/s^2, rad/s^2; likewise for a change of d_hat
      use_cbf: true             # ablation: false removes the CBF constraints
      use_disturbance_compensation: true   # ablation: false ignores the ESO's d_hat
      cbf_lambda: 10.0          # 1/s, Table 1; gamma = 1 - exp(-lambda step)
      robot_radius: 0.0         # m, added to every obstacle radius
      safety_margin: 0.04       # m, added as well (model error and the CBF holding at the nodes only; docs/SAFETY.md)
      mover_margin: 0.1         # s; a moving obstacle's radius grows by this times its speed (two movers closing from either side; docs/SAFETY.md)
      max_obstacles: 4          # obstacle slots in the problem (relevance filter keeps nearest)
      reach_speed: 1.0          # m/s the robot may add within the horizon (relevance test)
      relevance_margin: 0.5     # m
      slack_weight_l1: 1000.0   # CBF slack penalty (the slack is reported in diagnostics)
      slack_weight_l2: 10000.0
