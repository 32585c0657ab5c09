# @package _global_
# Table I architecture: resnet34 + transformer (one job of experiment=table1_ablation).
defaults:
  - override /encoder: resnet34
  - override /denoiser: transformer
