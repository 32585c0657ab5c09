# Basketball (Table I): pick up a tennis ball and place it into a toy basketball hoop.
name: basketball
dataset_path: data/basketball.zarr
image_size: [96, 96]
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
  case_seed: 0                # the 2 cases (initial layouts) derive from it
  jitter_m: 0.01              # per-episode placement noise around the case layout (m)
  jitter_yaw: 0.15            # ... and yaw noise (rad)
paper:                        # Table I (/work/shared/paper/table1_tasks.csv)
  n_demos: 100
  n_cases: 2
  avg_length_s: 22.07
  vpr: {res18_unet: 0.92, res18_transformer: 0.92, res34_transformer: 0.80, fpn_transformer: 0.867}   # Table I's VPR per architecture
  description: pick up a tennis ball and place it into a toy basketball hoop
