# The scale at which the studies learn on a 2-core CPU (issue 26; cpu_small stays the smoke test):
#   python -m diffusion_framework.studies study=table1 study/scale=cpu
# The paper's cases and demonstration counts (collecting them in the simulation is cheap; a training
# step costs the same whatever the buffer holds), 32x32 cameras, and the README demo's recipe
# (experiment=cpu_demo: 0.93 true success on pick_place's 4 layouts at 2,000 steps, three seeds) for
# a longer budget, the multi-step tasks twice as long. Each sweep votes once per case on each
# checkpoint and runs the chosen one again on 3 held-out trials per case, whose true success is
# the figure to compare with the paper's VPR. The budgets are the first ones being measured: the
# README's "The paper's experiments" says which have been.
defaults:
  - /schema/study/scale/cpu@_here_
  - _self_
name: cpu
image_size: [32, 32]               # every case and the paper's demo count: Scale's defaults
collect: [teleop.noise_std_m=0.02, teleop.return_home=false]
train: [experiment=cpu_demo, training.max_steps=6000, training.checkpoint_every=2]
task_train:
  block_pick: [training.max_steps=12000, training.checkpoint_every=3]
  ring_toss: [training.max_steps=12000, training.checkpoint_every=3]
  cup_stack: [training.max_steps=12000, training.checkpoint_every=3]
  which_cube: [training.max_steps=12000, training.checkpoint_every=3]
architecture:
  res18_unet: ["denoiser.down_dims=[64,128,256]"]   # the demo's UNet widths (the paper's are 4x)
evaluate: [n_trials=1, heldout_trials=3]
