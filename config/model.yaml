# Shared by every node that reads it (sim_node, eso_node, nmpc_node load it by themselves): the
# plant model (Table 1 of the paper) and the keys several nodes share, defined once here.
# A node skips a key of this wildcard section that it does not have (nmpc_node has no
# measurement_rate). Units: kg, m, kg m^2, m/s^2, degrees, Hz, N m.
/**:
  ros__parameters:
    control_rate: 50.0       # Hz: the control grid of the sim (lockstep waits for each command), ESO and NMPC
    measurement_rate: 200.0  # Hz: ballbot/measurement of the sim, the ESO's sample grid (>= 200 Hz with FOH)
    torque_limit: 10.0       # N m: the plant's wheel torque saturation (sim), applied by the ESO
                             # to the commands it pairs (the NMPC's own bound is nmpc.torque_limit)
    model:
      m_a: 4.65            # body mass (body + wheels) [kg]
      m_b: 0.6             # ball mass [kg]
      r_b: 0.11            # ball radius [m]
      r_c: 0.05            # omniwheel radius [m]
      J_a: [0.2, 0.2, 0.05]  # body inertia diag about its COM [kg m^2]
      J_b: 0.006           # ball inertia [kg m^2]
      J_c: 0.0002          # omniwheel inertia about its axle [kg m^2]
      l: 0.5               # ball centre to body COM [m]
      g: 9.81              # gravity [m/s^2]
      wheel_zenith_deg: 45.0   # omniwheel contact zenith angle alpha [deg]
