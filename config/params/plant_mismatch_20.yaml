# Plant mismatch for the simulator alone: body mass +20 %, COM height +15 % over config/model.yaml
# (which the ESO and the NMPC keep). Use: ballbot run --params config/params/plant_mismatch_20.yaml
sim_node:
  ros__parameters:
    model:
      m_a: 5.58            # kg, 4.65 * 1.2
      l: 0.575             # m, 0.5 * 1.15
