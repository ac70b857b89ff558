"""Live bridges from the ROS graph to viewers (Foxglove)."""
