# Paper sec. 4.1: track the line (0, 0) -> (3, 3) past two static obstacles of radius 0.3 m.
# The reference reaches (3, 3) at 3*sqrt(2)/0.3536 = 12.0 s; 3 s more let the robot settle.
name: paper_static
duration: 15.0                 # s of sim time
robot_radius: 0.0              # m, added to every obstacle radius in the safety distance
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]   # x, y, phi_x, phi_y, phi_z
reference:
  waypoints: [[0.0, 0.0], [3.0, 3.0]]
  speed: 0.3536                # m/s along the path
disturbance: paper             # eq. (26)
obstacles:                     # position at t: position + velocity * t
  - {position: [1.0, 1.2], velocity: [0.0, 0.0], radius: 0.3}
  - {position: [2.0, 1.8], velocity: [0.0, 0.0], radius: 0.3}
