# Overtaken from behind: a 0.2 m mover comes from behind-left at 0.35 m/s, faster than the
# 0.3 m/s reference, and crosses onto the path where a small static disc blocks the right side.
# Without a speed/relevance fix the mover hits the robot's back (issue: clearance -0.085 m).
name: safety_overtake
duration: 12.0                 # s of sim time
robot_radius: 0.1              # m
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference:
  waypoints: [[0.0, 0.0], [4.0, 0.0]]
  speed: 0.3                   # m/s, slower than the mover
disturbance: none
obstacles:                     # position at t: position + velocity * t
  - {position: [-0.220, 0.910], velocity: [0.3289, -0.1197], radius: 0.2}    # the overtaker, 0.35 m/s
  - {position: [2.5, -0.45], velocity: [0.0, 0.0], radius: 0.15}       # blocks the right side
