# Plant mismatch for the simulator alone: the corner (+20 %, +20 %, +20 %) of the +-20 % box in
# body mass, COM height and body inertia over config/model.yaml (which the ESO and the NMPC keep);
# the worst corner measured (docs/SAFETY.md). Use:
# ballbot run --params config/params/plant_mismatch_box_corner.yaml
sim_node:
  ros__parameters:
    model:
      m_a: 5.58                 # kg, 4.65 * 1.2
      l: 0.6                    # m, 0.5 * 1.2
      J_a: [0.24, 0.24, 0.06]   # kg m^2, [0.2, 0.2, 0.05] * 1.2
