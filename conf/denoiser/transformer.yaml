# Action tokens attending causally to each other, a diffusion-step token and the obs tokens.
# Knobs and defaults (n_layers, n_heads, width, n_cond_layers, p_drop_emb, p_drop_attn, causal):
# diffusion_framework/model/transformer.py (TransformerDenoiserConfig).
defaults:
  - /schema/denoiser/transformer@_here_
  - _self_
