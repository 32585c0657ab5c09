# ResNet34 per camera whose C2-C5 maps feed a Feature Pyramid Network; its levels are
# pooled (average or keypoints) and fused into one embedding (the paper's best perception module).
# Knobs and defaults (fpn_channels, and ResNetEncoderConfig's): diffusion_framework/model/encoders.py
# (FPNEncoderConfig).
defaults:
  - /schema/encoder/fpn_resnet34@_here_
  - _self_
