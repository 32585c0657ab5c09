# Offscreen MuJoCo cameras: camera_0 global view (placed here), camera_1 on the wrist.
type: sim
setup: default            # recorded as the episodes' camera_setup
global_camera:
  pos: [0.62, 0.0, 0.62]
  lookat: [-0.02, 0.0, 0.08]
  fovy: 55
latency_s: {camera_0: 0.0, camera_1: 0.0}   # simulated pipeline delay: frames arrive this much later
