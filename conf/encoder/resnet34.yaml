# ResNet34 per camera (GroupNorm; its last map average-pooled, or pooled into keypoints) + the low-dim state.
# Knobs and defaults: diffusion_framework/model/encoders.py (ResNetEncoderConfig).
defaults:
  - /schema/encoder/resnet34@_here_
  - _self_
backbone: resnet34
