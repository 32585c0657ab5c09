# ResNet18 per camera (GroupNorm, global average pool of C5) + the low-dim state.
_target_: diffusion_framework.model.encoders.ObsEncoder
_partial_: true            # the policy adds shape_meta and image_size
backbone: resnet18
pretrained_path: null      # local torchvision ImageNet state dict (.pth); never downloaded
share_rgb_model: false     # true: one backbone for all cameras
crop_ratio: 0.875          # random crop in training, centre crop in eval (96 -> 84)
imagenet_norm: true
feature_dim: null          # int: project each camera's features to this size
