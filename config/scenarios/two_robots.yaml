# Issue 8: two ballbots in namespaces robot1 and robot2 share one graph (one sim process hosting
# both plants, one /clock). Their straight paths cross at right angles at (1.5, 1.5): robot1 is
# there at 6.0 s, robot2 (slower) at 7.8 s. On their references they would come within
# v1 v2 dt / |v| = 0.41 m, less than the 0.5 m sum of their radii. (A near-simultaneous arrival
# makes a symmetric stand-off that the timed references then force through: seen with 1.07 s.)
# Each robot's obstacle node tracks the other's ballbot/odom as a moving obstacle of the other's
# radius (velocity halved: each robot takes half the responsibility), so each CBF keeps the pair
# apart. Each static obstacle sits 0.30 m off one robot's line (0.12 m inside its safety
# distance), away from the crossing so that the two encounters do not overlap: robot1 passes its obstacle at about 2.4 s, robot2 at
# about 12 s, both more than 1.8 m from the other robot then.
name: two_robots
duration: 17.5                 # s of sim time: robot2 reaches (0, 3) at 15.6 s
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
    reference: {waypoints: [[3.0, 0.0], [0.0, 3.0]], speed: 0.272}
obstacles:
  - {position: [0.39, 0.81], velocity: [0.0, 0.0], radius: 0.15}   # robot1's line, at (0.6, 0.6)
  - {position: [0.88, 2.55], velocity: [0.0, 0.0], radius: 0.15}   # robot2's line, at (0.67, 2.33)
