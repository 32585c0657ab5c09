# CupStack (Table I): stack the purple cup onto the blue one, then the unpainted cup on top.
# Keys, types and defaults (image_size, sim's case_seed and jitter): diffusion_framework/env/task_config.py
# (TaskConfig).
defaults:
  - /schema/task/base@_here_
  - _self_
name: cup_stack
dataset_path: data/cup_stack.zarr
shape_meta:
  obs:
    camera_0: {type: rgb}
    camera_1: {type: rgb}
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}
n_cases: 10
time_limit_s: 40              # the scripted expert takes 19 s on average (26 s at most in 200 episodes)
sim:
  task: cup_stack
paper:                        # the paper's Table I
  n_demos: 200
  n_cases: 10
  avg_length_s: 28.49
  vpr: {res18_unet: 0.26, res18_transformer: 0.575, res34_transformer: 0.70, fpn_transformer: 0.80}   # Table I's VPR per architecture
  description: stack the purple cup onto the blue one then the unpainted cup on top
