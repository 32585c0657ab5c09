# The simulated 2-finger gripper arm in end-effector space (mocap target, slide-joint fingers).
# Knobs and defaults: diffusion_framework/env/robots/sim_robot.py (SimArmConfig).
defaults:
  - /schema/robot/sim@_here_
  - _self_
