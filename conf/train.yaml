# Train a diffusion policy.
#   python train.py task=pick_place encoder=fpn_resnet34 denoiser=transformer
#   python train.py -m encoder=resnet18,resnet34,fpn_resnet34 denoiser=unet,transformer
#   python train.py experiment=table1_ablation
#   python train.py 'task=[pick_place,block_pick]'                 # multi-task: buffers combined
#   python train.py task=block_pick 'training.init_from="<run>/checkpoints/epoch=0650.ckpt"'   # quoted: the name has an =
#   python train.py training.resume=true hydra.run.dir=<existing run dir>
defaults:
  # train.yaml's own settings (the windows n_obs_steps / horizon / n_action_steps, seed, policy, logging),
  # their defaults and types: diffusion_framework/train_config.py (TrainConfig; the policy block:
  # diffusion_framework/policy/config.py)
  - /schema/main/train@_here_
  - task: pick_place
  - encoder: resnet18
  - denoiser: transformer
  - optimizer: ${denoiser}     # each denoiser's own AdamW recipe (conf/optimizer/)
  # The training loop's settings, their defaults and ranges: diffusion_framework/model/training_config.py
  - /schema/train/dataset@dataset                # DatasetConfig: val_ratio, filters, max_episodes, ...
  - /schema/train/dataloader@dataloader          # DataLoaderConfig: batch_size, num_workers, pin_memory
  - /schema/train/val_dataloader@val_dataloader  # ValDataLoaderConfig: batch_size, num_workers
  - /schema/train/ema@ema                        # EMAConfig (diffusion_framework/model/ema.py): the EMA's warm-up
  - /schema/train/training@training              # TrainingConfig: budget, grad clip, validation, checkpoints, resume
  - _self_
  - experiment: null           # after _self_, so a preset's values win over this file's

hydra:
  run:
    dir: outputs/train/${df_task_tag:${hydra:overrides.task},${task.name}}/${df_arch_tag:${hydra:runtime.choices.encoder},${hydra:runtime.choices.denoiser}}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/train/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${df_task_tag:${hydra:overrides.task},${task.name}}/${df_arch_tag:${hydra:runtime.choices.encoder},${hydra:runtime.choices.denoiser}}
  job:
    chdir: false
