# A squeeze from the standard safety campaign (config/campaigns/safety.yaml: class mix, scenario 6):
# a static disc beside the path, a mover crossing it from the right and a second one converging
# from ahead-left. Run with config/params/plant_squeeze.yaml (the campaign's plant for it:
# mass +4.6 %, COM height -11.6 %, inertia +6.6 %). With the CBF and speed rows holding only
# 0.1 s ahead it collided (graph -0.099 m, in-process -0.082 m at 1.88 m/s); docs/SAFETY.md.
name: safety_squeeze
duration: 8.2
robot_radius: 0.15
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  waypoints:
  - [0.0, 0.0]
  - [1.4824, -0.45]
  speed: 0.2527
disturbance: none
obstacles:
- position: [1.0197, -0.3665]
  velocity: [0.0, 0.0]
  radius: 0.1047
- position: [1.2087, -0.6995]
  velocity: [-0.1781, 0.1888]
  radius: 0.1679
- position: [1.6923, 0.9605]
  velocity: [-0.3565, -0.4579]
  radius: 0.2234
