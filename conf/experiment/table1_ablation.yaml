# @package _global_
# The paper's Table I ablation: four encoder/denoiser combinations, run one after the other.
#   python train.py experiment=table1_ablation task=block_pick
hydra:
  mode: MULTIRUN
  sweeper:
    params:
      +experiment/table1: res18_unet,res18_transformer,res34_transformer,fpn_transformer
