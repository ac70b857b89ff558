# A wedge from the standard safety campaign (config/campaigns/safety.yaml: class mix, scenario
# 13): the reference runs through the 0.10 m gap between two static discs, which the robot's
# 0.30 m body cannot pass, beside a third disc, with a mover crossing later. Run with
# config/params/plant_wedge.yaml (the campaign's plant for it: mass -12.8 %, COM height +15.7 %,
# inertia -17.3 %) and the paper's D(t). Without the governor's closed-gap rule the robot
# pressed into the gap for 5 s and then hit a disc (graph -0.048 m); docs/SAFETY.md.
name: safety_wedge
duration: 10.0
robot_radius: 0.15
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  waypoints:
  - [0.0, 0.0]
  - [-1.4189, -2.1252]
  speed: 0.32
disturbance: paper
obstacles:
- {position: [-0.8864, -0.6935], velocity: [0.0, 0.0], radius: 0.1863}
- {position: [-0.7909, -1.2888], velocity: [0.0, 0.0], radius: 0.2177}
- {position: [-0.3513, -0.8312], velocity: [0.0, 0.0], radius: 0.2673}
- {position: [1.6837, -0.3184], velocity: [-0.5049, -0.2154], radius: 0.214}
