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

dataset:
  val_ratio: 0.05
  filters: null                  # e.g. {operator: [alice], case: [0, 1], camera_setup: [fixed]}
  max_episodes: null             # per buffer, after the filters: a seeded subset (nested: 60 of them are among 120's)
  in_memory: true
  image_dtype: uint8             # images cross the DataLoader as uint8; the policy scales them to [0, 1] on its device
  normalizer_mode: limits

dataloader:
  batch_size: 64
  num_workers: 4
  pin_memory: true

val_dataloader:
  batch_size: 64
  num_workers: 2

ema:
  update_after_step: 0
  inv_gamma: 1.0
  power: 0.75
  min_value: 0.0
  max_value: 0.9999

training:
  device: auto                   # auto: cuda if available, else cpu
  num_epochs: 600
  max_steps: null                # a budget in gradient steps instead (the last epoch is cut short there)
  stop_after_epoch: null         # end this invocation early (time-boxed jobs); resume later
  lr_scheduler: cosine
  grad_clip_norm: 1.0            # null: no clipping
  amp: false                     # bf16 autocast on the training device; on a CPU only with AMX/AVX512-BF16 (bench/train_step.py)
  channels_last: false           # the encoder's image convolutions in NHWC layout (GPUs' tensor cores; same results)
  compile: false                 # torch.compile the training step's loss and its backward (same results; compiles at start)
  use_ema: true
  val_every: 1                   # epochs
  val_mse_batches: 1             # batches of val action MSE (predict_action vs. ground truth)
  checkpoint_every: 50           # epochs; checkpoints/epoch=0050.ckpt, plus latest.ckpt every epoch
  checkpoint_steps: []           # also at these gradient steps: checkpoints/step<N>.ckpt (learning curves)
  resume: false                  # continue from <run dir>/checkpoints/latest.ckpt
  init_from: null                # checkpoint whose model + EMA weights start this run
  dataset_paths: null            # list of replay buffers; default: the task's (or tasks') dataset_path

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
