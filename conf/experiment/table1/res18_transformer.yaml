# @package _global_
# Table I architecture: resnet18 + transformer (one job of experiment=table1_ablation).
defaults:
  - override /encoder: resnet18
  - override /denoiser: transformer
