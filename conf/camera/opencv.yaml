# Any two cameras OpenCV opens: V4L2 device indices (or video files, for replays).
type: opencv
setup: default
sources: {camera_0: 0, camera_1: 2}
latency_s: {camera_0: 0.1, camera_1: 0.1}
