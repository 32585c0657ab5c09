# Terminal keys (works over ssh -t). w/s a/d r/f jog x y z, q/e i/k j/l rotate, o/c gripper,
# space clutch, n start, v save, x discard, y mark success, Q quit.
# Knobs and defaults: diffusion_framework/env/teleop/keyboard.py (KeyboardTeleopConfig).
defaults:
  - /schema/teleop/keyboard@_here_
  - _self_
