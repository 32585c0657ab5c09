# ResNet18 per camera (GroupNorm; its last map average-pooled, or pooled into keypoints) + the low-dim state.
# Knobs and defaults (pool, num_keypoints, crop_ratio, feature_dim, stem_maxpool, stages, share_rgb_model,
# pretrained_path, ...): diffusion_framework/model/encoders.py (ResNetEncoderConfig).
defaults:
  - /schema/encoder/resnet18@_here_
  - _self_
