# PickPlace (Table I): grab a bottle and place it into a paper-plate receptacle.
# Keys, types and defaults (image_size, sim's case_seed and jitter): diffusion_framework/env/task_config.py
# (TaskConfig).
defaults:
  - /schema/task/base@_here_
  - _self_
name: pick_place
dataset_path: data/pick_place.zarr
shape_meta:
  obs:
    camera_0: {type: rgb}     # global view; shape (3, *image_size)
    camera_1: {type: rgb}     # wrist view
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}        # target eef pose (x y z ox oy oz) + gripper PWM
n_cases: 10                   # the task's cases (initial layouts), on hardware as in the simulation
time_limit_s: 25              # an episode or trial ends after this long
paper:                        # the paper's Table I
  n_demos: 280
  n_cases: 10
  avg_length_s: 16.35
  vpr: {res18_unet: 0.92, res18_transformer: 0.92, res34_transformer: 0.80, fpn_transformer: 0.82}   # Table I's VPR per architecture
  description: grab a bottle and place it into a paper plate receptacle
sim:                          # the simulated twin
  task: pick_place            # name in diffusion_framework.sim.tasks
