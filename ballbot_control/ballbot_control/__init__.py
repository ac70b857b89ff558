"""Control side of the ballbot: the Extended State Observer and the CBF-NMPC.

Pure modules (no rclpy): :mod:`~ballbot_control.eso` (observer, lockstep sync),
:mod:`~ballbot_control.nmpc` (controller, RTI solvers, CBF, fallback) and
:mod:`~ballbot_control.reference` (trajectories and reference sources; ``reference.inputs``
is the ROS-facing part). ROS nodes: :mod:`~ballbot_control.eso_node`,
:mod:`~ballbot_control.nmpc_node`.
"""
