"""Obstacle side of the ballbot: scenario files, constant-velocity prediction, velocity estimation
and the ``obstacles_node`` that broadcasts the obstacle picture on ``ballbot/obstacles``.

Pure modules (no rclpy): :mod:`~ballbot_obstacles.prediction`, :mod:`~ballbot_msgs_py.scenario`,
:mod:`~ballbot_obstacles.world`. The ROS node is :mod:`~ballbot_obstacles.obstacles_node`.
"""
