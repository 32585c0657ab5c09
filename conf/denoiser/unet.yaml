# 1-D temporal UNet with FiLM conditioning on the diffusion step and the observation features.
_target_: diffusion_framework.model.unet1d.ConditionalUnet1D
_partial_: true            # the policy adds input_dim, cond_dim, horizon, n_obs_steps
down_dims: [256, 512, 1024]
step_embed_dim: 128
kernel_size: 5
n_groups: 8
