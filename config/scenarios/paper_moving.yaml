# Paper sec. 4.2, eq. (28): two obstacles that cross the line (0, 0) -> (3, 3).
# Same reference as paper_static: it reaches (3, 3) at 12.0 s; 3 s more let the robot settle.
name: paper_moving
duration: 15.0                 # s of sim time
robot_radius: 0.0              # m
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  waypoints: [[0.0, 0.0], [3.0, 3.0]]
  speed: 0.3536                # m/s
disturbance: paper
obstacles:                     # O_i(t) = O_i(0) + O_i_dot * t
  - {position: [0.0, 1.0], velocity: [0.23, -0.09], radius: 0.3}
  - {position: [2.0, 0.0], velocity: [-0.04, 0.25], radius: 0.25}
