# RingToss (Table I): place the red ring onto a white peg, then the yellow ring.
name: ring_toss
dataset_path: data/ring_toss.zarr
image_size: [96, 96]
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
  case_seed: 0                # the 10 cases (initial layouts) derive from it
  jitter_m: 0.01              # per-episode placement noise around the case layout (m)
  jitter_yaw: 0.15            # ... and yaw noise (rad)
paper:                        # Table I (/work/shared/paper/table1_tasks.csv)
  n_demos: 100
  n_cases: 10
  avg_length_s: 40.28
  vpr: {res18_unet: 0.26, res18_transformer: 0.60, res34_transformer: 0.70, fpn_transformer: 0.72}   # Table I's VPR per architecture
  description: place the red ring onto a white peg then the yellow ring
