# @package _global_
# Table I architecture: fpn_resnet34 + transformer (one job of experiment=table1_ablation).
defaults:
  - override /encoder: fpn_resnet34
  - override /denoiser: transformer
