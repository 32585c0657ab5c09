# ResNet34 per camera whose C2-C5 maps feed a Feature Pyramid Network; the four levels are
# average-pooled and fused into one embedding (the paper's best perception module).
_target_: diffusion_framework.model.encoders.ObsEncoder
_partial_: true            # the policy adds shape_meta and image_size
backbone: fpn_resnet34
pretrained_path: null      # local torchvision ImageNet state dict (.pth); never downloaded
share_rgb_model: false     # true: one backbone for all cameras
crop_ratio: 0.875          # random crop in training, centre crop in eval (96 -> 84)
imagenet_norm: true
feature_dim: null          # int: project each camera's features to this size
fpn_channels: 128
