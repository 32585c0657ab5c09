# PickPlace (Table I): grab a bottle and place it into a paper-plate receptacle.
name: pick_place
dataset_path: data/pick_place.zarr
image_size: [96, 96]          # H, W of both cameras, as recorded and as trained
shape_meta:
  obs:
    camera_0: {type: rgb}     # global view; shape (3, *image_size)
    camera_1: {type: rgb}     # wrist view
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}        # target eef pose (x y z ox oy oz) + gripper PWM
n_cases: 10                   # the task's cases (initial layouts), on hardware as in the simulation
time_limit_s: 25              # an episode or trial ends after this long
paper:                        # Table I (shared/paper/table1_tasks.csv)
  n_demos: 280
  n_cases: 10
  avg_length_s: 16.35
  vpr: {res18_unet: 0.92, res18_transformer: 0.92, res34_transformer: 0.80, fpn_transformer: 0.82}   # Table I's VPR per architecture
  description: grab a bottle and place it into a paper plate receptacle
sim:                          # the simulated twin
  task: pick_place            # name in diffusion_framework.sim.tasks
  case_seed: 0                # the 10 cases (initial layouts) derive from it
  jitter_m: 0.01              # per-episode placement noise around the case layout (m)
  jitter_yaw: 0.15            # ... and yaw noise (rad)
