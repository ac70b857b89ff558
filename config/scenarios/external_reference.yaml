# Issue 8: no built-in reference. The robot balances in place at its initial position until a
# planner sends one (examples/external_planner.py: an L-shaped Path (0, 0) -> (1.2, 0) -> (1.2, 1.0),
# then a goal, then cmd_vel). The obstacle sits across the L's first leg, slightly off its axis
# (a disc centred exactly on a straight path invites a symmetric stand-off), so the CBF must
# steer around it. duration is an upper bound: the planner's run takes about 20 s of sim time.
name: external_reference
duration: 60.0                 # s of sim time
robot_radius: 0.0              # m
initial_state: [0.0, 0.0, 0.0, 0.0, 0.0]
reference: external            # wait for ballbot/plan, /goal_pose or ballbot/cmd_vel
disturbance: none
obstacles:
  - {position: [0.6, 0.06], velocity: [0.0, 0.0], radius: 0.15}
