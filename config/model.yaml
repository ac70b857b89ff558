# Plant parameters, Table 1 of the paper. Read by every node (sim, ESO, NMPC) so that all use
# one model. Units: kg, m, kg m^2, m/s^2, degrees for the omniwheel zenith angle.
/**:
  ros__parameters:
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
