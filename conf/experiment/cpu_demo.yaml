# @package _global_
# The README's main job: the small CPU recipe (experiment=cpu_small) with a ResNet18 / UNet policy
# that learns pick_place on a 2-core CPU within a budget of 2,000 gradient steps (32x32 cameras, set
# at collection time with task.image_size=[32,32]; .ci/demo collects its demonstrations with
# injected noise, teleop.noise_std_m=0.02). The paper's sizes are the defaults of conf/train.yaml;
# drop this preset on a GPU.
defaults:
  - cpu_small
  - override /encoder: resnet18
  - override /denoiser: unet

denoiser:
  down_dims: [64, 128, 256]      # a quarter of the paper's widths
