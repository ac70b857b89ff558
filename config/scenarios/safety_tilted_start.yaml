# Start tilted by 8 deg (phi_x: the body leans towards -y) with a disc 0.35 m away on that side:
# catching the fall must not carry the robot into it, faster than the speed limit, or past 20 deg.
name: safety_tilted_start
duration: 10.0                 # s of sim time
robot_radius: 0.1              # m
initial_state: [0.0, 0.0, 0.1396, 0.0, 0.0]   # phi_x = 8 deg
reference:
  waypoints: [[0.0, 0.0], [3.0, 3.0]]
  speed: 0.3536                # m/s
disturbance: paper
obstacles:
  - {position: [0.05, -0.65], velocity: [0.0, 0.0], radius: 0.2}    # on the side it falls to
  - {position: [1.0, 1.2], velocity: [0.0, 0.0], radius: 0.3}
  - {position: [2.0, 1.8], velocity: [0.0, 0.0], radius: 0.3}
