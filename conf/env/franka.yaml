# env=real on a Franka: robot=franka and a workspace box and home pose in the Franka's base frame
# (metres from the base, TCP = the hand's fingertip frame):
#   python collect.py env=franka env.robot.host=172.16.0.2 teleop=keyboard operator=alice
# Measure your cell and shrink the box to it before the first run.
defaults:
  - real
  - override /robot@robot: franka
  - _self_

home:
  pose: [0.5, 0.0, 0.4, 3.14159, 0.0, 0.0]   # in front of the base, gripper pointing down
safety:
  workspace_low: [0.3, -0.35, 0.05]
  workspace_high: [0.75, 0.35, 0.6]
