# The plant of safety_squeeze.yaml (the campaign's draw for mix scenario 6): the simulator's
# model off the one the ESO and the NMPC use by the factors m_a 1.046, l 0.884, J_a 1.066.
# The controller runs with its defaults; on ten equal intervals
# (config/params/nmpc_equal_intervals.yaml) this squeeze collides (-0.099 m).
sim_node:
  ros__parameters:
    model:
      m_a: 4.86595995
      l: 0.4420095
      J_a: [0.2132746, 0.2132746, 0.05331865]
