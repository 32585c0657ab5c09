# Small enough for a 2-core CPU: 32x32 cameras, 2 cases per task, a tenth of each task's demo count,
# the small CPU recipe (experiment=cpu_small) for 50 gradient steps, one checkpoint, 2 trials per
# case. It runs every stage of a study for real; 50 steps teach a policy nothing, so its tables
# check the machinery and the wall time, not the paper's figures (the README demo's 2,000 steps do
# learn pick_place).
defaults:
  - /schema/study/scale/cpu_small@_here_
  - _self_
name: cpu_small
image_size: [32, 32]
max_cases: 2
demo_fraction: 0.1
collect: [teleop.noise_std_m=0.02, teleop.return_home=false]
train: [experiment=cpu_small, training.max_steps=50, training.checkpoint_every=1000]
architecture:
  res18_unet: ["denoiser.down_dims=[64,128,256]"]   # the demo's UNet widths (the paper's are 4x)
evaluate: [n_trials=2]
