# Offscreen MuJoCo cameras: camera_0 global view, camera_1 on the wrist. The default global placement
# (high and steep: the table fills the frame, so small objects stay visible at 32x32) and the knobs:
# diffusion_framework/env/cameras/rigs.py (SimCameraRig).
defaults:
  - /schema/camera/sim@_here_
  - _self_
