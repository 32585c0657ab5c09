# BlockPick (Table I): the red cube to the red plate, then the green cube to the left plate.
name: block_pick
dataset_path: data/block_pick.zarr
image_size: [96, 96]
shape_meta:
  obs:
    camera_0: {type: rgb}
    camera_1: {type: rgb}
    state: {type: low_dim, keys: [robot_eef_pose, robot_gripper_pwm], shape: [7]}
  action: {shape: [7]}
n_cases: 10
time_limit_s: 40
paper:                        # Table I (shared/paper/table1_tasks.csv)
  n_demos: 330
  n_cases: 10
  avg_length_s: 24.02
  vpr: {res18_unet: 0.63, res18_transformer: 0.74, res34_transformer: 0.56, fpn_transformer: 0.70}   # Table I's VPR per architecture
  description: pick the red cube to the red plate then the green cube to the left plate
sim:
  task: block_pick
  case_seed: 0                # the 10 cases (initial layouts) derive from it
  jitter_m: 0.01              # per-episode placement noise around the case layout (m)
  jitter_yaw: 0.15            # ... and yaw noise (rad)
