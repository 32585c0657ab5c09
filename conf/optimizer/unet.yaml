# AdamW as Diffusion Policy trains its CNN (1-D UNet) policies; chosen with denoiser=unet.
lr: 1.0e-4
betas: [0.95, 0.999]
eps: 1.0e-8
weight_decay: 1.0e-6           # the encoder's and the denoiser's weight matrices
denoiser_weight_decay: 1.0e-6
lr_warmup_steps: 500
fused: true                    # one fused AdamW kernel over all parameters (CPU and CUDA); false: per-tensor loop
