# AdamW as Diffusion Policy trains its CNN (1-D UNet) policies; chosen with denoiser=unet.
# The shared knobs and their defaults: diffusion_framework/model/optimizer.py (AdamWRecipeConfig).
defaults:
  - /schema/optimizer/adamw@_here_
  - _self_
betas: [0.95, 0.999]
denoiser_weight_decay: 1.0e-6
lr_warmup_steps: 500
