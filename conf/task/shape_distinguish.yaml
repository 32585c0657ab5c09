# ShapeDistinguish (Table I): put the foam shape matching the drawn card onto the plate.
# Keys, types and defaults (image_size, sim's case_seed and jitter): diffusion_framework/env/task_config.py
# (TaskConfig).
defaults:
  - /schema/task/base@_here_
  - _self_
name: shape_distinguish
dataset_path: data/shape_distinguish.zarr
shape_meta:
  obs:
    camera_0: {type: rgb}
    camera_1: {type: rgb}
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}
n_cases: 10
time_limit_s: 25              # the scripted expert takes 10 s on average (14 s at most in 200 episodes)
sim:
  task: shape_distinguish
paper:                        # the paper's Table I
  n_demos: 120
  n_cases: 10
  avg_length_s: 12.73
  vpr: {res18_unet: 0.167, res18_transformer: 0.33, res34_transformer: 0.20, fpn_transformer: 0.42}   # Table I's VPR per architecture
  description: select the foam shape matching the drawn shape and transfer it
