# A real arm and two real cameras, wall-clock time. Plug your arm in by naming the class of
# its Robot adapter (diffusion_framework.env.robots.base.Robot):
#   python collect.py env=real env.robot._target_=my_lab.arms.MyArm teleop=keyboard operator=alice
defaults:
  - /camera@cameras: realsense        # or: /camera@cameras: opencv
  - _self_
  - optional latency: measured        # conf/env/latency/measured.yaml, written by python -m diffusion_framework.env.calibrate

robot:
  _target_: ???           # your Robot subclass (connect/get_state/command/stop/close)

control_hz: 10
n_obs_steps: 2
action_horizon_s: 2.0     # actions timestamped further ahead than this are dropped
render: true
seed: 0
latency:                  # measure them: python -m diffusion_framework.env.calibrate (writes conf/env/latency/measured.yaml)
  robot_action_s: 0.1     # command this much before an action's due time (controller delay)
  robot_obs_s: 0.0        # subtract from robot state timestamps
home:                     # where the arm waits before every episode and trial (TCP pose, robot base frame)
  pose: null              # [x, y, z, rx, ry, rz]; null: no homing
  speed_m_s: 0.05         # slow, and the safety limits below apply too
  speed_rad_s: 0.25
  tolerance_m: 0.005
  tolerance_rad: 0.05
  timeout_s: 10.0         # after the path: how long the arm may take to settle within tolerance
safety:                   # measure your cell before the first run and shrink these to it
  workspace_low: [-0.3, -0.35, 0.01]
  workspace_high: [0.3, 0.35, 0.4]
  max_translation_per_step: 0.03   # m per control step (0.3 m/s at 10 Hz)
  max_rotation_per_step: 0.2       # rad per control step
  max_nonfinite_per_episode: 0     # on hardware the first NaN/inf action stops the episode
