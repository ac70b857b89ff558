# The NMPC with its first shooting interval one control period (the constraints then hold where
# the command takes the robot before the next solve) and the margins measured with it:
# `--params config/params/nmpc_short_first_interval.yaml`, or these keys in your own file.
# Measured in the standard campaign: 7 collisions in 320 against 24 with the defaults; not the
# default because an obstacle swept through the robot (forced infeasibility) tips it over
# (docs/SAFETY.md, "The first interval").
nmpc_node:
  ros__parameters:
    nmpc:
      short_first_interval: true
      safety_margin: 0.04
      speed_margin: 0.2
