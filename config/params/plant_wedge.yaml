# The plant of safety_wedge.yaml (the campaign's draw for mix scenario 13): the simulator's
# model off the one the ESO and the NMPC use by the factors m_a 0.872, l 1.157, J_a 0.827.
sim_node:
  ros__parameters:
    model:
      m_a: 4.05297255
      l: 0.5783395
      J_a: [0.1653496, 0.1653496, 0.0413374]
