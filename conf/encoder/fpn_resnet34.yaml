# ResNet34 per camera whose C2-C5 maps feed a Feature Pyramid Network; its levels are
# pooled (average or keypoints) and fused into one embedding (the paper's best perception module).
_target_: diffusion_framework.model.encoders.ObsEncoder
_partial_: true            # the policy adds shape_meta and image_size
backbone: fpn_resnet34
pretrained_path: null      # local torchvision ImageNet state dict (.pth); never downloaded
share_rgb_model: false     # true: one backbone for all cameras
crop_ratio: 0.875          # random crop in training, centre crop in eval (96 -> 84)
imagenet_norm: true
feature_dim: null          # int: project each camera's features to this size
fpn_channels: 128
pool: avg                  # avg | spatial_softmax (keypoints: expected image coordinates of learned maps)
num_keypoints: 32          # per camera, with pool=spatial_softmax
stem_maxpool: true         # false: half the trunk's stride (small images keep a map with extent)
stages: 4                  # ResNet stages kept (4: up to C5; 3 ends at C4, stride 16)
