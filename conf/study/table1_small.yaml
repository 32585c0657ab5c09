# study=table1 at the CPU-small scale (conf/study/scale/cpu_small.yaml).
defaults:
  - table1
  - override scale@scale: cpu_small
  - _self_
