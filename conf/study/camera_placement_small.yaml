# study=camera_placement at the CPU-small scale (conf/study/scale/cpu_small.yaml).
defaults:
  - camera_placement
  - override scale@scale: cpu_small
  - _self_
finetune: [training.max_steps=50]
architecture: res18_unet         # the fastest on a CPU (table1_small trains its BlockPick policy too)
