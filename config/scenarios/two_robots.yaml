# Issue 8: two ballbots in namespaces robot1 and robot2 share one graph (one sim process hosting
# both plants, one /clock). Their straight paths cross at (1.5, 1.5): robot1 is there at 6.0 s,
# robot2 (slower, to break the symmetry) at 7.1 s, when they would be 0.32 m apart, less than the
# 0.5 m sum of their radii. Each robot's obstacle node tracks the other's ballbot/odom as a
# moving obstacle of the other's radius. Each static obstacle sits 0.28 m off one robot's line.
name: two_robots
duration: 18.0                 # s of sim time: robot2 reaches (0, 3) at 14.1 s
robot_radius: 0.25             # m, against the static obstacles (summary metrics)
disturbance: none
robots:
  - namespace: robot1
    radius: 0.25
    initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
    reference: {waypoints: [[0.0, 0.0], [3.0, 3.0]], speed: 0.3536}
  - namespace: robot2
    radius: 0.25
    initial_state: [3.0, 0.0, 0.0, 0.0, 0.0]
    reference: {waypoints: [[3.0, 0.0], [0.0, 3.0]], speed: 0.3}
obstacles:
  - {position: [0.9, 1.3], velocity: [0.0, 0.0], radius: 0.2}
  - {position: [1.7, 0.9], velocity: [0.0, 0.0], radius: 0.2}
