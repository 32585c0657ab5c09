# Any two cameras OpenCV opens: V4L2 device indices (or video files, for replays).
# Knobs and defaults: diffusion_framework/env/cameras/rigs.py (OpenCVCameraRig).
defaults:
  - /schema/camera/opencv@_here_
  - _self_
