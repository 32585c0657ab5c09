# The global camera low and in front, looking across the table (camera-placement generalization).
defaults:
  - /schema/camera/sim@_here_
  - _self_
setup: low
global_camera:
  pos: [0.55, 0.0, 0.28]
  lookat: [-0.05, 0.0, 0.03]
  fovy: 55
