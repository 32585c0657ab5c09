# The task's scripted expert (simulation only): reads true object poses, seeded human-like variation;
# noise_std_m > 0 injects noise (DART). Knobs and defaults: diffusion_framework/env/teleop/scripted.py
# (ScriptedTeleopConfig).
defaults:
  - /schema/teleop/scripted@_here_
  - _self_
