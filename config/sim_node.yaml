# Plant simulator (python -m ballbot_sim.sim_node). Rates in Hz (whole nanoseconds per period,
# each period a multiple of the one below it), times in s (sim time unless "wall"), torques in N m.
# Model parameters come from config/model.yaml (model.*).
sim_node:
  ros__parameters:
    mode: lockstep            # lockstep (bit-for-bit reproducible) | realtime (wall-clock paced)
    integration_rate: 1000.0  # RK4 step
    measurement_rate: 200.0   # ballbot/measurement (the ESO needs >= 200 Hz with FOH: eso.py)
    control_rate: 50.0        # lockstep: the sim waits for the command stamped at each instant
    clock_rate: 100.0         # /clock; its period must divide the control period (every control
                              # instant is a tick). Each tick wakes every sim-time node, so not 500 Hz
    ground_truth_rate: 100.0  # ballbot/ground_truth/{odom,state}
    diagnostics_rate: 1.0     # /diagnostics (sim time)
    torque_limit: 10.0        # saturation of each wheel torque [N m] (not given in the paper)
    disturbance: paper        # paper = D(t) of eq. (26) | none
    initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]   # q0 = [x, y, phi_x, phi_y, phi_z]; q_dot0 = 0
    initial_states: []        # several plants: 5 values per entry of robot_namespaces, flattened
    robot_namespaces: [""]    # one plant per namespace; [""] = the node's own namespace
    duration: 0.0             # end of the run [s]; 0 = run until stopped
    resend_timeout: 0.1       # lockstep: re-send the measurement after this long [wall s] (a
                              # start-up estimate can be lost before ESO and NMPC are matched)
    min_ground_truth_subscribers: 0   # wait for this many matched ground_truth/state subscribers (orchestrator: monitor + recorder), so no run loses its first instants
    min_clock_subscribers: 0  # wait for this many matched /clock subscriptions (orchestrator: the obstacle node's two and each controller's time source), so t = 0 reaches every sim-time node
    start_timeout: 0.0        # give up if no peers after this long [wall s]; 0 = wait forever
    compile: true             # compile the RK4 integrator to C (cached in ~/.cache/ballbot)
