"""What an action, a pose and an observation are, written once.

A pose is x y z (metres, robot base frame) then a rotation vector (radians); an action is the target
pose then the gripper's PWM (microseconds); the robot state is the same 7 numbers measured. Images
come from `camera_0` (the global view) and `camera_1` (the wrist).
"""
POSITION = slice(0, 3)
ROTATION = slice(3, 6)
POSE_DIM = 6
POSE = slice(0, POSE_DIM)
PWM = POSE_DIM
ACTION_DIM = POSE_DIM + 1
GLOBAL_CAMERA = "camera_0"
WRIST_CAMERA = "camera_1"
CAMERA_KEYS = (GLOBAL_CAMERA, WRIST_CAMERA)
