# A Universal Robots arm over ur-rtde (pip install -e '.[ur]'): servoL streamed at the arm's rate towards
# each command, reached at its time. Use it with env=real:
#   python collect.py env=real robot@env.robot=ur env.robot.host=192.168.1.10 teleop=spacemouse operator=alice
# e-series streams at 500 Hz; a CB3 needs env.robot.servo_hz=125. Gripper on an analog output:
# env.robot.gripper_analog_out=0. Knobs and defaults: diffusion_framework/env/robots/ur.py (URArmConfig).
defaults:
  - /schema/robot/ur@_here_
  - _self_
