# WhichCube (Table I): place three pink cubes onto their corresponding identity cards.
# Sim twin: three pink cubes of three sizes, each onto the card sized for it (diffusion_framework/sim/tasks/which_cube.py).
# Keys, types and defaults (image_size, sim's case_seed and jitter): diffusion_framework/env/task_config.py
# (TaskConfig).
defaults:
  - /schema/task/base@_here_
  - _self_
name: which_cube
dataset_path: data/which_cube.zarr
shape_meta:
  obs:
    camera_0: {type: rgb}     # global view; shape (3, *image_size)
    camera_1: {type: rgb}     # wrist view
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}        # target eef pose (x y z ox oy oz) + gripper PWM
n_cases: 10                   # the paper's cases (initial layouts)
time_limit_s: 60              # an episode or trial ends after this long (~2x the expert's episode)
paper:                        # the paper's Table I
  n_demos: 80
  n_cases: 10
  avg_length_s: 29.69
  vpr: {res18_unet: 0.083, res18_transformer: 0.33, res34_transformer: 0.35, fpn_transformer: 0.35}   # Table I's VPR per architecture
  description: place three pink cubes onto their corresponding identity cards
sim:                          # the simulated twin
  task: which_cube            # name in diffusion_framework.sim.tasks
