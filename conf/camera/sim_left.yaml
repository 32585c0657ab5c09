# The global camera moved to the other side (camera-placement generalization); the wrist camera is fixed.
defaults:
  - /schema/camera/sim@_here_
  - _self_
setup: left
global_camera:
  pos: [0.45, -0.45, 0.55]
  lookat: [0.0, 0.0, 0.06]
