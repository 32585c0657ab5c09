# Table I: the ten tasks x the four architectures at the paper's demo counts.
# The study's knobs and defaults: diffusion_framework/studies/table1.py.
defaults:
  - /schema/study/table1@_here_
  - scale@scale: paper
  - _self_
