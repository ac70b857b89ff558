# The NMPC on ten equal 0.1 s intervals, without the body-rate rows, with the margins that go
# with that grid (0.02 m, 0.1 m/s): `--params config/params/nmpc_equal_intervals.yaml`, or these
# keys in your own file. For comparison only: in the standard campaign it collides far more often
# than the defaults (docs/SAFETY.md, "The first interval" and "Body rates").
nmpc_node:
  ros__parameters:
    nmpc:
      short_first_interval: false
      body_rate_limit: 0.0
      safety_margin: 0.02
      speed_margin: 0.1
