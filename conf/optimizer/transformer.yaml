# AdamW as Diffusion Policy trains its Transformer policies (lower beta2, stronger decay on the
# denoiser's matrices, a longer warm-up); chosen with denoiser=transformer.
defaults:
  - /schema/optimizer/adamw@_here_
  - _self_
betas: [0.9, 0.95]
denoiser_weight_decay: 1.0e-3  # biases, norms and position embeddings never decay
lr_warmup_steps: 1000
