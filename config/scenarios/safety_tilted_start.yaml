# Start tilted by 8 deg about both axes, 0.45 m from a static disc: the recovery lunge must not
# reach the obstacle, and the tilt must stay below 20 deg.
name: safety_tilted_start
duration: 10.0                 # s of sim time
robot_radius: 0.1              # m
initial_state: [0.0, 0.0, 0.1396, -0.1396, 0.0]   # phi_x = 8 deg, phi_y = -8 deg
reference:
  waypoints: [[0.0, 0.0], [3.0, 3.0]]
  speed: 0.3536                # m/s
disturbance: paper
obstacles:
  - {position: [1.0, 1.2], velocity: [0.0, 0.0], radius: 0.3}
  - {position: [-0.35, 0.55], velocity: [0.0, 0.0], radius: 0.2}
  - {position: [2.0, 1.8], velocity: [0.0, 0.0], radius: 0.3}
