# Two Intel RealSense cameras (pip install '.[realsense]'); null serial = the only connected device.
type: realsense
setup: default
serials: {camera_0: null, camera_1: null}
latency_s: {camera_0: 0.1, camera_1: 0.1}
