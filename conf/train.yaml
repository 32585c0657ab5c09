# Train a diffusion policy.
#   python train.py task=pick_place encoder=fpn_resnet34 denoiser=transformer
#   python train.py -m encoder=resnet18,resnet34,fpn_resnet34 denoiser=unet,transformer
#   python train.py experiment=table1_ablation
#   python train.py 'task=[pick_place,block_pick]'                 # multi-task: buffers combined
#   python train.py task=block_pick training.init_from=<run>/checkpoints/epoch=0650.ckpt
#   python train.py training.resume=true hydra.run.dir=<existing run dir>
defaults:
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

_target_: workspaces.train_diffusion_workspace.TrainDiffusionWorkspace

# Observation / action windows (eval reads these too).
n_obs_steps: 2
horizon: 16
n_action_steps: 8
seed: 42

policy:
  _target_: diffusion_framework.policy.diffusion_policy.DiffusionPolicy
  shape_meta: ${task.shape_meta}
  image_size: ${task.image_size}
  encoder: ${encoder}
  denoiser: ${denoiser}
  noise_scheduler:
    _target_: diffusers.DDPMScheduler
    num_train_timesteps: 100
    beta_schedule: squaredcos_cap_v2
    clip_sample: true
    prediction_type: epsilon
  horizon: ${horizon}
  n_obs_steps: ${n_obs_steps}
  n_action_steps: ${n_action_steps}
  rotation_6d: true              # learn poses with a 6-D rotation; false: raw rotation vectors
  rotation_normalization: limits # identity: the 6-D rotation's components (in [-1, 1]) are not stretched
  relative_position: false       # true: learn the chunk's positions as offsets from the arm's current position
  inference_scheduler: ddim      # default sampler of predict_action; eval may change it
  num_inference_steps: 10

logging:
  mode: offline                  # offline | online | disabled
  project: diffusion_framework
  name: null                     # default: the run dir relative to outputs/train
  group: null                    # default: a multirun's sweep dir (its runs side by side); tags: task/encoder/denoiser

hydra:
  run:
    dir: outputs/train/${df_task_tag:${hydra:overrides.task},${task.name}}/${hydra:runtime.choices.encoder}-${hydra:runtime.choices.denoiser}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/train/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${df_task_tag:${hydra:overrides.task},${task.name}}/${hydra:runtime.choices.encoder}-${hydra:runtime.choices.denoiser}
  job:
    chdir: false
