"""Obstacle side of the ballbot: constant-velocity prediction, velocity estimation, the obstacle
world of a scenario, and the ``obstacles_node`` that broadcasts it on ``ballbot/obstacles``.

Pure modules (no rclpy): :mod:`~ballbot_obstacles.prediction`, :mod:`~ballbot_obstacles.world`
(scenario files themselves are parsed by :mod:`ballbot_msgs_py.scenario`). ROS-facing:
:mod:`~ballbot_obstacles.fast_markers` and the node :mod:`~ballbot_obstacles.obstacles_node`.
"""
