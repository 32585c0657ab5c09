# Basketball, then Basketball + BlockPick fine-tuned 50 epochs, against BlockPick from scratch.
# The study's knobs and defaults: diffusion_framework/studies/multitask_finetune.py.
defaults:
  - /schema/study/multitask_finetune@_here_
  - scale@scale: paper
  - _self_
