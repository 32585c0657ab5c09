# A Franka arm (Panda/FR3) and its hand over franky-control (pip install -e '.[franka]'); the FCI
# address is the one knob most cells change: env.robot.host=172.16.0.2.
# Knobs and defaults: diffusion_framework/env/robots/franka.py (FrankaConfig).
defaults:
  - /schema/robot/franka@_here_
  - _self_
