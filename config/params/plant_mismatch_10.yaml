# Plant mismatch for the simulator alone: body mass and COM height +10 % over config/model.yaml
# (which the ESO and the NMPC keep). Use: ballbot run --params config/params/plant_mismatch_10.yaml
sim_node:
  ros__parameters:
    model:
      m_a: 5.115           # kg, 4.65 * 1.1
      l: 0.55              # m, 0.5 * 1.1
