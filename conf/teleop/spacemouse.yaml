# 3Dconnexion SpaceMouse (pip install -e '.[spacemouse]'): the puck's deflection is the target's velocity.
# Button 0 gripper (toggle; teleop.gripper_mode=hold), button 1 start / save (hold 1 s: discard), Ctrl-C quit.
# Map the device onto your robot's base frame with teleop.axes_to_base (rows: base x, y, z).
# Knobs and defaults: diffusion_framework/env/teleop/spacemouse.py (SpaceMouseTeleopConfig).
defaults:
  - /schema/teleop/spacemouse@_here_
  - _self_
