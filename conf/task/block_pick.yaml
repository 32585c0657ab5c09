# BlockPick (Table I): the red cube to the red plate, then the green cube to the left plate.
# Keys, types and defaults (image_size, sim's case_seed and jitter): diffusion_framework/env/task_config.py
# (TaskConfig).
defaults:
  - /schema/task/base@_here_
  - _self_
name: block_pick
dataset_path: data/block_pick.zarr
shape_meta:
  obs:
    camera_0: {type: rgb}
    camera_1: {type: rgb}
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}
n_cases: 10
time_limit_s: 40
paper:                        # the paper's Table I
  n_demos: 330
  n_cases: 10
  avg_length_s: 24.02
  vpr: {res18_unet: 0.63, res18_transformer: 0.74, res34_transformer: 0.56, fpn_transformer: 0.70}   # Table I's VPR per architecture
  description: pick the red cube to the red plate then the green cube to the left plate
sim:
  task: block_pick
