"""Control side of the ballbot: the Extended State Observer and (later) the CBF-NMPC.

Pure modules (no rclpy): :mod:`~ballbot_control.eso.observer`. ROS nodes: :mod:`~ballbot_control.eso_node`.
"""
