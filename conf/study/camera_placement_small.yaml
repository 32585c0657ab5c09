# study=camera_placement at the CPU-small scale (conf/study/scale/cpu_small.yaml).
defaults:
  - camera_placement
  - override scale@scale: cpu_small
  - _self_
finetune: [training.max_steps=50]
