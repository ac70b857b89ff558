# Plant simulator (python -m ballbot_sim.sim_node). Rates in Hz (whole nanoseconds per period,
# each period a multiple of the one below it), times in s (sim time unless "wall"), torques in N m.
# The model, the measurement and control rates and the torque limit come from config/model.yaml;
# the node loads both files by itself. -p scenario_file:=PATH sets the initial state(s), the
# robot namespaces and the disturbance from a scenario.
sim_node:
  ros__parameters:
    mode: lockstep            # lockstep (bit-for-bit reproducible) | realtime (wall-clock paced)
    integration_rate: 1000.0  # RK4 step
    clock_rate: 100.0         # /clock; its period must divide the control period (every control
                              # instant is a tick). Each tick wakes every sim-time node, so not 500 Hz
    ground_truth_rate: 100.0  # ballbot/ground_truth/{odom,state}
    diagnostics_rate: 1.0     # /diagnostics (sim time)
    disturbance: paper        # paper = D(t) of eq. (26) | none
    initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]   # q0 = [x, y, phi_x, phi_y, phi_z]; q_dot0 = 0
    initial_states: []        # several plants: 5 values per entry of robot_namespaces, flattened
    robot_namespaces: [""]    # one plant per namespace; [""] = the node's own namespace
    duration: 0.0             # end of the run [s]; 0 = run until stopped
    resend_timeout: 0.1       # lockstep: re-send the measurement after this long [wall s] (a
                              # start-up estimate can be lost before ESO and NMPC are matched)
    min_ground_truth_subscribers: 0   # wait for this many matched ground_truth/state subscribers (orchestrator: monitor + recorder), so no run loses its first instants
    min_measurement_subscribers: 1  # wait for this many matched subscribers of each plant's measurement (orchestrator: the ESO + the recorder: a recorder alone let a real-time run start before its ESO had matched, which then saw nothing for 0.39 s)
    min_clock_subscribers: 0  # wait for this many matched /clock subscriptions (orchestrator: the obstacle node's two and each controller's time source), so t = 0 reaches every sim-time node
    start_timeout: 0.0        # give up if no peers after this long [wall s]; 0 = wait forever
    first_command_timeout: 0.0  # realtime: hold t = 0 until every controller has answered it, failing after this long [wall s] (orchestrator: 10); 0 = start the clock at once
    compile: true             # compile the RK4 integrator to C (cached in ~/.cache/ballbot)
    scenario_file: ""         # a scenario's initial state(s), namespaces and disturbance; "" = none
