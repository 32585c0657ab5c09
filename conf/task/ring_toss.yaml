# RingToss (Table I): place the red ring onto a white peg, then the yellow ring.
# Keys, types and defaults (image_size, sim's case_seed and jitter): diffusion_framework/env/task_config.py
# (TaskConfig).
defaults:
  - /schema/task/base@_here_
  - _self_
name: ring_toss
dataset_path: data/ring_toss.zarr
shape_meta:
  obs:
    camera_0: {type: rgb}
    camera_1: {type: rgb}
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}
n_cases: 10
time_limit_s: 50
sim:
  task: ring_toss
paper:                        # the paper's Table I
  n_demos: 100
  n_cases: 10
  avg_length_s: 40.28
  vpr: {res18_unet: 0.26, res18_transformer: 0.60, res34_transformer: 0.70, fpn_transformer: 0.72}   # Table I's VPR per architecture
  description: place the red ring onto a white peg then the yellow ring
