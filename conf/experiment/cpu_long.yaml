# @package _global_
# The longer CPU recipe (a few hours on 2 cores): the demo's small keypoint ResNet18 + UNet trained
# for 20,000 gradient steps, the budget at which image diffusion policies trained from scratch
# start to work reliably. Train it on demonstrations that each have a layout of their own, so the
# policy can generalise beyond its cases:
#   python collect.py task=pick_place task.image_size=[32,32] task.n_cases=100 teleop=scripted \
#     teleop.noise_std_m=0.02 teleop.return_home=false operator=scripted_expert n_episodes=100 \
#     dataset_path=data/pick_place_100layouts.zarr
#   python train.py experiment=cpu_long task.image_size=[32,32] task.n_cases=100 \
#     'training.dataset_paths=[data/pick_place_100layouts.zarr]'
#   python eval_real.py run_dir=<run> 'cases=[0,1,2,3,4,5,6,7,8,9]' heldout_trials=5               # seen layouts
#   python eval_real.py run_dir=<run> 'cases=[0,1,2,3,4,5,6,7,8,9]' case_seed=1 eval_dir=<run>/eval_unseen
# block_pick the same way (task=block_pick, n_episodes=100 into its own buffer); its demonstrations are
# twice as long, so an epoch is ~510 steps: add training.checkpoint_every=10, and training.amp=true
# (bf16, CPUs with AMX) trains the 20,000 steps in about 1.5 hours on one core (README).
defaults:
  - cpu_demo
training:
  max_steps: 20000
  checkpoint_every: 20         # epochs; 100 demonstrations of ~80 steps make ~250 steps an epoch
optimizer:
  lr_warmup_steps: 500
