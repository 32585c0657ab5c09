# Two Intel RealSense cameras (pip install '.[realsense]'); null serial = the only connected device.
# With two cameras connected set both serials (camera_0 global, camera_1 wrist), or start refuses to guess.
type: realsense
setup: default
serials: {camera_0: null, camera_1: null}
latency_s: {camera_0: 0.1, camera_1: 0.1}   # used only for frames without global device time
