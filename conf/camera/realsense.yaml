# Two Intel RealSense cameras (pip install -e '.[realsense]'); null serial = the only connected device.
# With two cameras connected set both serials (camera_0 global, camera_1 wrist), or start refuses to guess.
# Knobs and defaults: diffusion_framework/env/cameras/rigs.py (RealSenseCameraRig).
defaults:
  - /schema/camera/realsense@_here_
  - _self_
