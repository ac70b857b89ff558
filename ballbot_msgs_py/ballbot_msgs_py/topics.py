"""Topic names and frame ids of the ballbot graph: the one place they are spelled.

Every name is relative to the robot's namespace (``/robot1/...`` when the orchestrator sets one),
except the graph-global ones (``/clock``, ``/diagnostics``, ``/goal_pose``).

========================================  ==============================  ===================
topic                                     type                            publisher
========================================  ==============================  ===================
``/clock``                                rosgraph_msgs/Clock             sim_node
``ballbot/measurement``                   sensor_msgs/JointState          sim_node
``ballbot/ground_truth/odom``             nav_msgs/Odometry               sim_node
``ballbot/ground_truth/state``            sensor_msgs/JointState          sim_node
``joint_states``                          sensor_msgs/JointState          sim_node
``ballbot/wheel_torque_cmd``              sensor_msgs/JointState          nmpc_node
``ballbot/estimate``                      sensor_msgs/JointState          eso_node
``ballbot/odom``                          nav_msgs/Odometry               eso_node
``ballbot/obstacles``                     visualization_msgs/MarkerArray  obstacles_node
``ballbot/plan``                          nav_msgs/Path                   orchestrator/planner
``ballbot/nmpc/predicted_path``           nav_msgs/Path                   nmpc_node
``tf`` (``/tf`` at the root namespace)     tf2_msgs/TFMessage              eso_node, sim_node
``tf_static``                             tf2_msgs/TFMessage (latched)    eso_node
``robot_description``                     std_msgs/String (latched)       eso_node
``/diagnostics``                          diagnostic_msgs/DiagnosticArray every node
========================================  ==============================  ===================
"""

from __future__ import annotations

CLOCK = "/clock"
DIAGNOSTICS = "/diagnostics"
GOAL_POSE = "/goal_pose"

MEASUREMENT = "ballbot/measurement"
GROUND_TRUTH_ODOM = "ballbot/ground_truth/odom"
GROUND_TRUTH_STATE = "ballbot/ground_truth/state"
WHEEL_TORQUE_CMD = "ballbot/wheel_torque_cmd"
ESTIMATE = "ballbot/estimate"
ODOM = "ballbot/odom"
OBSTACLES = "ballbot/obstacles"
PLAN = "ballbot/plan"
PREDICTED_PATH = "ballbot/nmpc/predicted_path"
CMD_VEL = "ballbot/cmd_vel"
#: relative, as Nav2's namespaced robots use them: ``/tf`` at the root namespace, ``/robot1/tf``
TF = "tf"
TF_STATIC = "tf_static"
ROBOT_DESCRIPTION = "robot_description"
#: the omniwheels' angle, speed and applied torque, named as the URDF's wheel joints
JOINT_STATES = "joint_states"

ODOM_FRAME = "odom"
BASE_FRAME = "base_link"
#: child frame of the ground truth's odom transform, beside the estimate's base_link
GROUND_TRUTH_FRAME = "base_link_ground_truth"

#: Generalized-coordinate names, in the order of q = [x, y, phi_x, phi_y, phi_z].
COORDINATE_NAMES = ("x", "y", "phi_x", "phi_y", "phi_z")
#: Omniwheel joint names, in the order of u = [tau_1, tau_2, tau_3].
WHEEL_NAMES = ("wheel_1", "wheel_2", "wheel_3")
