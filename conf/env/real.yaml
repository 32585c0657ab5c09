# A real arm and two real cameras, wall-clock time. Plug your arm in by naming the class of
# its Robot adapter (diffusion_framework.env.robots.base.Robot) and its arguments:
#   python collect.py env=real env.robot._target_=my_lab.arms.MyArm +env.robot.host=10.0.0.2 teleop=keyboard operator=alice
# Every knob and its default: diffusion_framework/env/config.py (RealEnvConfig, EnvSettings).
defaults:
  - /schema/env/real@_here_
  - /robot@robot: null               # or robot@env.robot=ur on the command line (conf/robot/ur.yaml)
  - /camera@cameras: realsense        # or: /camera@cameras: opencv
  - _self_
  - optional latency: measured        # lab/env/latency/measured.yaml (the lab directory), written by python -m diffusion_framework.env.calibrate

robot:
  _target_: ???           # your Robot subclass (connect/get_state/command/stop/close)

latency:                  # measure them: python -m diffusion_framework.env.calibrate (writes lab/env/latency/measured.yaml)
  robot_action_s: 0.1     # command this much before an action's due time (controller delay)
# home.pose: where the arm waits before every episode and trial, [x, y, z, rx, ry, rz] (TCP pose, robot
# base frame), e.g. env.home.pose=[0.0,0.0,0.25,3.1416,0.0,0.0]; unset: no homing. Speeds, tolerances: HomeConfig
safety:                   # measure your cell before the first run and shrink the workspace to it
  max_translation_per_step: 0.03   # m per control step (0.3 m/s at 10 Hz)
  max_rotation_per_step: 0.2       # rad per control step
  max_nonfinite_per_episode: 0     # on hardware the first NaN/inf action stops the episode
