# MuJoCo simulation of the arm, its two cameras and the task's objects (deterministic, simulated time).
# Every knob and its default: diffusion_framework/env/config.py (SimEnvConfig, EnvSettings).
defaults:
  - /schema/env/sim@_here_
  - /robot@robot: sim
  - /camera@cameras: sim
  - _self_
