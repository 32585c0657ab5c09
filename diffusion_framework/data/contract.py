"""What an action, a pose and an observation are, written once.

A pose is x y z (metres, robot base frame) then a rotation vector (radians); an action is the target
pose then the gripper's PWM (microseconds); the robot state is the same 7 numbers measured. Images
come from `camera_0` (the global view) and `camera_1` (the wrist).
"""
POSITION = slice(0, 3)
ROTATION = slice(3, 6)
POSE = slice(0, 6)
PWM = 6
ACTION_DIM = 7
CAMERA_KEYS = ("camera_0", "camera_1")  # global, wrist
