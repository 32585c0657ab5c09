# Action tokens attending causally to each other, a diffusion-step token and the obs tokens.
_target_: diffusion_framework.model.transformer.TransformerDenoiser
_partial_: true            # the policy adds input_dim, cond_dim, horizon, n_obs_steps
n_layers: 8
n_heads: 4
width: 256
n_cond_layers: 0           # 0: an MLP over the condition tokens; >0: a transformer encoder
p_drop_emb: 0.0
p_drop_attn: 0.3
causal: true
