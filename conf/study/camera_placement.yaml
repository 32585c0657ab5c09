# BlockPick's global camera at two placements x 40 demos, fine-tuned 100 epochs, evaluated at four.
# The study's knobs and defaults: diffusion_framework/studies/camera_placement.py.
defaults:
  - /schema/study/camera_placement@_here_
  - scale@scale: paper
  - _self_
