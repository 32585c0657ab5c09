# PickBig (Table I): out of three candidates pick the largest cubes from two and place them on a plate.
# Sim twin: three same-coloured cubes of clearly different sizes; the largest onto the plate, the others off it.
# Keys, types and defaults (image_size, sim's case_seed and jitter): diffusion_framework/env/task_config.py
# (TaskConfig).
defaults:
  - /schema/task/base@_here_
  - _self_
name: pick_big
dataset_path: data/pick_big.zarr
shape_meta:
  obs:
    camera_0: {type: rgb}     # global view; shape (3, *image_size)
    camera_1: {type: rgb}     # wrist view
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}        # target eef pose (x y z ox oy oz) + gripper PWM
n_cases: 6                    # the paper's cases (initial layouts)
time_limit_s: 25              # an episode or trial ends after this long (~2x the expert's episode)
paper:                        # the paper's Table I
  n_demos: 120
  n_cases: 6
  avg_length_s: 11.88
  vpr: {res18_unet: 0.267, res18_transformer: 0.50, res34_transformer: 0.267, fpn_transformer: 0.766}   # Table I's VPR per architecture
  description: out of three candidates pick the largest cubes from two and place them on a plate
sim:                          # the simulated twin
  task: pick_big              # name in diffusion_framework.sim.tasks
