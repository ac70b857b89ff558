# A small campaign for the tests: four short runs (4 s of sim time), one of which is made to
# fail on purpose (a node refuses its parameters), to show that a failed run is recorded and the
# others go on.
name: smoke
seed: 11
classes:
  - {name: crossing, runs: 2, disturbance: paper, plant_mismatch: 0.1,
     ranges: {move_time: [3.0, 3.0], settle_time: 1.0, ref_speed: [0.4, 0.4]}}
  - {name: tilted_start, runs: 1, disturbance: none,
     ranges: {move_time: [3.0, 3.0], settle_time: 1.0, ref_speed: [0.4, 0.4],
              static_fraction: [0.6, 0.9], static_radius: [0.1, 0.15]}}
  - name: broken            # injected failure: the controller refuses a negative horizon
    type: crossing
    runs: 1
    ranges: {move_time: [3.0, 3.0], settle_time: 1.0, ref_speed: [0.4, 0.4]}
    params: {nmpc.horizon: -1.0}
