# AdamW as Diffusion Policy trains its Transformer policies (lower beta2, stronger decay on the
# denoiser's matrices, a longer warm-up); chosen with denoiser=transformer.
lr: 1.0e-4
betas: [0.9, 0.95]
eps: 1.0e-8
weight_decay: 1.0e-6           # the encoder's weight matrices
denoiser_weight_decay: 1.0e-3  # the transformer's; biases, norms and position embeddings never decay
lr_warmup_steps: 1000
fused: true                    # one fused AdamW kernel over all parameters (CPU and CUDA); false: per-tensor loop
