# The reference ends inside a static obstacle: the robot must stop short (within 0.3 m of the
# disc's boundary) and hold, not orbit it.
name: safety_blocked_goal
duration: 12.0                 # s of sim time; the reference reaches (2.4, 0) at 8.0 s
robot_radius: 0.1              # m
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  waypoints: [[0.0, 0.0], [2.4, 0.0]]
  speed: 0.3                   # m/s
disturbance: none
obstacles:
  - {position: [2.4, 0.0], velocity: [0.0, 0.0], radius: 0.4}
