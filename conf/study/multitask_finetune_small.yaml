# study=multitask_finetune at the CPU-small scale (conf/study/scale/cpu_small.yaml).
defaults:
  - multitask_finetune
  - override scale@scale: cpu_small
  - _self_
pretrain: []                     # the scale's budget: the same Basketball policy as table1_small's
finetune: [training.max_steps=50]
architecture: res18_unet         # the fastest on a CPU (table1_small trains its Basketball policy too)
