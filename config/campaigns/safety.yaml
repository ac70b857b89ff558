# The standard safety campaign: 320 random feasible scenarios, each run with the CBF on and off
# (640 runs). Every scenario draws, from its own seed, whether the paper's disturbance (eq. 26)
# acts, and how far the plant's body mass, COM height and body inertia are off the model the
# ESO and the NMPC use (each by a factor in [0.8, 1.2]). Both draws are the same in both variants,
# so the two columns compare the same situations.
#
# Feasible by construction (the generator asserts it): no obstacle within 0.3 m of the robot's
# body (radius 0.15 m) at t = 0, obstacle speeds <= 0.8 m/s, no moving obstacle that would hit a
# robot at rest at its start or at the reference's end. Scenarios last 8-12 s of sim time.
#
#   ballbot campaign config/campaigns/safety.yaml --out out/campaign      (make campaign)
name: safety
seed: 2026
robot_radius: 0.15
reach_tolerance_m: 0.15
tilt_limit_deg: 20.0
speed_limit_m_s: 1.0          # the controller's default nmpc.speed_limit; summary.md counts runs above it
classes:
  - {name: crossing, runs: 45, disturbance: random, plant_mismatch: 0.2}       # 1-2 movers, 60-120 deg
  - {name: head_on, runs: 45, disturbance: random, plant_mismatch: 0.2}        # from ahead, 10-30 deg off
  - {name: overtaking, runs: 45, disturbance: random, plant_mismatch: 0.2}     # from behind, faster
  - {name: crowd, runs: 45, disturbance: random, plant_mismatch: 0.2}          # 10-40 obstacles
  - {name: narrow_gap, runs: 40, disturbance: random, plant_mismatch: 0.2}     # 0.1-0.4 m wider than the robot
  - {name: blocked_goal, runs: 40, disturbance: random, plant_mismatch: 0.2}   # reference ends inside an obstacle
  - {name: tilted_start, runs: 40, disturbance: random, plant_mismatch: 0.2}   # 3-8 deg initial tilt
  - {name: mix, runs: 20, disturbance: random, plant_mismatch: 0.2}            # 2-4 of crossing/head-on/overtaking/static
variants:
  nmpc.use_cbf: [true, false]
