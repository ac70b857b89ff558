"""Shared ROS-facing helpers: topic names, QoS, message conversions and MCAP bag I/O.

Modules that touch rclpy or message classes are imported explicitly by nodes; importing this
package itself pulls in nothing heavy.
"""
