# Basketball (Table I): pick up a tennis ball and place it into a toy basketball hoop.
# Keys, types and defaults (image_size, sim's case_seed and jitter): diffusion_framework/env/task_config.py
# (TaskConfig).
defaults:
  - /schema/task/base@_here_
  - _self_
name: basketball
dataset_path: data/basketball.zarr
shape_meta:
  obs:
    camera_0: {type: rgb}
    camera_1: {type: rgb}
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}
n_cases: 2
time_limit_s: 25
sim:
  task: basketball
paper:                        # the paper's Table I
  n_demos: 100
  n_cases: 2
  avg_length_s: 22.07
  vpr: {res18_unet: 0.92, res18_transformer: 0.92, res34_transformer: 0.80, fpn_transformer: 0.867}   # Table I's VPR per architecture
  description: pick up a tennis ball and place it into a toy basketball hoop
