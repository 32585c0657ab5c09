# 1-D temporal UNet with FiLM conditioning on the diffusion step and the observation features.
# Knobs and defaults (down_dims, step_embed_dim, kernel_size, n_groups): diffusion_framework/model/unet1d.py
# (ConditionalUnet1DConfig).
defaults:
  - /schema/denoiser/unet@_here_
  - _self_
