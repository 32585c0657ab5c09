# Demonstration scaling: PickSmall 60 -> PickBig 120 -> PickBigV2 240 demos.
# The study's knobs and defaults: diffusion_framework/studies/demo_scaling.py.
defaults:
  - /schema/study/demo_scaling@_here_
  - scale@scale: paper
  - _self_
