# Offscreen MuJoCo cameras: camera_0 global view (placed here), camera_1 on the wrist.
type: sim
setup: default            # recorded as the episodes' camera_setup
global_camera:           # high and steep: the table fills the frame, so small objects stay visible at 32x32
  pos: [0.38, 0.0, 0.62]
  lookat: [-0.02, 0.0, 0.02]
  fovy: 48
latency_s: {camera_0: 0.0, camera_1: 0.0}   # simulated pipeline delay: frames arrive this much later
