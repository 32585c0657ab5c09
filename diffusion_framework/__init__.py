"""Diffusion-policy robot learning: data, models, policies, envs, simulation, evaluation."""
