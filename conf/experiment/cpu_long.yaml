# @package _global_
# The CPU recipe for demonstrations that each have a layout of their own: the demo's small keypoint
# ResNet18 + UNet (experiment=cpu_demo) on a 10,000-step cosine schedule with 500 warm-up steps.
# On 100 pick_place demonstrations on 100 layouts it learns the task, not its layouts, for every
# training seed measured (docs/results.md, "Layouts it never saw"): about 1.5-2 hours on one core.
#   python collect.py task=pick_place task.image_size=[32,32] task.n_cases=100 teleop=scripted \
#     teleop.noise_std_m=0.02 teleop.return_home=false operator=scripted_expert n_episodes=100 \
#     dataset_path=data/pick_place_100layouts.zarr
#   python train.py experiment=cpu_long task.image_size=[32,32] task.n_cases=100 \
#     'training.dataset_paths=[data/pick_place_100layouts.zarr]'
#   python eval_real.py run_dir=<run> 'cases=[0,1,2,3,4,5,6,7,8,9]' heldout_trials=5               # seen layouts
#   python eval_real.py run_dir=<run> 'cases=[0,1,2,3,4,5,6,7,8,9]' case_seed=1 eval_dir=<run>/eval_unseen
# block_pick the same way (task=block_pick, n_episodes=100 into its own buffer); its demonstrations are
# twice as long (~510 steps an epoch), and its figures were measured with training.max_steps=20000.
defaults:
  - cpu_demo
training:
  max_steps: 10000
  checkpoint_every: 8          # epochs; 100 demonstrations of ~80 steps make ~220 steps an epoch
optimizer:
  lr_warmup_steps: 500
