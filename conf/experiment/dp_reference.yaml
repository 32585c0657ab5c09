# @package _global_
# Diffusion Policy's reference recipe for a real-robot image policy, built from this framework's modules
# with the settings of its diffusion_policy/config/train_diffusion_unet_real_image_workspace.yaml and
# eval_real_robot.py: ResNet18 per camera (GroupNorm, not shared, ImageNet-normalised input, a random
# crop of 90%, its last map average-pooled), two observation frames, absolute action chunks, epsilon
# prediction over 100 cosine-scheduled diffusion steps, AdamW 1e-4 with 500 warm-up steps and cosine
# decay, EMA (power 0.75), batch 64, and DDIM with 16 steps at evaluation. Its 1-D UNet is (512, 1024,
# 2048) wide; bench/time_to_success.py says which widths it ran. The side-by-side bench against
# experiment=cpu_demo:
#   python bench/time_to_success.py --buffer <buffer> --recipe ours=experiment=cpu_demo \
#       --recipe dp=experiment=dp_reference
defaults:
  - override /encoder: resnet18
  - override /denoiser: unet

n_obs_steps: 2
horizon: 16
n_action_steps: 8
policy:
  relative_position: false
  rotation_normalization: limits
  num_inference_steps: 16
  noise_scheduler:
    num_train_timesteps: 100
    beta_schedule: squaredcos_cap_v2
    prediction_type: epsilon
encoder:
  pool: avg
  stem_maxpool: true
  stages: 4
  feature_dim: null
  crop_ratio: 0.9
  share_rgb_model: false
  imagenet_norm: true
denoiser:
  down_dims: [512, 1024, 2048]
  step_embed_dim: 128
  kernel_size: 5
  n_groups: 8
optimizer:
  lr: 1.0e-4
  betas: [0.95, 0.999]
  eps: 1.0e-8
  weight_decay: 1.0e-6
  denoiser_weight_decay: 1.0e-6
  lr_warmup_steps: 500
training:
  lr_scheduler: cosine
dataloader:
  batch_size: 64
  num_workers: 0                 # the buffer is in memory; workers only add copies on 2 cores
val_dataloader:
  batch_size: 64
  num_workers: 0
ema:
  power: 0.75
  max_value: 0.9999
