# @package _global_
# The small CPU recipe, for any encoder and denoiser: what lets a diffusion policy learn from 32x32
# cameras within a few thousand gradient steps on a 2-core CPU (collect at task.image_size=[32,32]).
# experiment=cpu_demo is this recipe with the README demo's architecture; the studies' CPU scale
# (conf/scale/cpu_small.yaml) puts it under each Table I architecture.
n_obs_steps: 1                   # one frame per camera: 1.33x the training steps per CPU minute

policy:
  relative_position: true        # chunks start where the arm is: with absolute targets a briefly trained policy
                                 # reads its position from the images, ignores the state and jumps between chunks
  rotation_normalization: identity  # the 6-D rotation's components are already in [-1, 1]
  noise_scheduler:
    prediction_type: sample      # predict the clean chunk: ~10x lower val action error than epsilon after 1 CPU epoch
encoder:
  pool: spatial_softmax          # 32 keypoints per camera: where the objects are, not only what
  stem_maxpool: false            # at 32x32 the two stages below end at an 8x8 map (the full trunk: 1x1)
  stages: 2
  feature_dim: 64                # project each camera's 64 keypoint coordinates to 64 features
  crop_ratio: 1.0                # no random crop: in 10 epochs it costs more (lost object positions) than it gives
training:
  max_steps: 2000                # the budget, in gradient steps
  checkpoint_every: 4            # epochs
optimizer:
  lr: 1.0e-3
  lr_warmup_steps: 50
dataloader:
  batch_size: 32
  num_workers: 0                 # the buffer is in memory; workers only add copies on 2 cores
val_dataloader:
  num_workers: 0
