# study=demo_scaling at the CPU-small scale (conf/study/scale/cpu_small.yaml).
defaults:
  - demo_scaling
  - override scale@scale: cpu_small
  - _self_
