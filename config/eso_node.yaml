# eso_node parameters (ballbot_control/eso_node.py). Units: Hz, s, N m.
# The plant model and the shared rates and torque limit come from config/model.yaml; the node
# loads both files by itself (--ros-args --params-file FILE overrides them).
eso_node:
  ros__parameters:
    alpha_1: 4.1                # observer gains of eq. (13), Table 1; H of eq. (14) must be Hurwitz
    alpha_2: 8.1
    alpha_3: 1.5
    epsilon: 0.005              # poles at eig(H)/epsilon: -41.1, -389.5 +/- 374.6j rad/s (Table 1: 0.01; docs/SAFETY.md)
    measurement_hold: foh       # foh: q linear between samples (accurate); zoh: q_{k-1} held
    estimate_rate: 0.0          # Hz; 0 = an estimate for every measurement
    mode: lockstep              # lockstep | realtime (no waiting; latest command, zero before any)
    max_pending: 2000           # measurements held while waiting for a command (then dropped)
    compile_model: true         # compile b(q)u and f_known to C (cached in ~/.cache/ballbot)
    diagnostics_period: 1.0     # s of sim time between /diagnostics messages
