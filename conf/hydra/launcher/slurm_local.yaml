# The slurm preset's jobs on this machine, without SLURM (submitit's local executor: one process per
# job, all at once): to try a sweep, and what tests/test_slurm.py runs.
#   python train.py -m hydra/launcher=slurm_local seed=0,1
# Same run dirs and resume as hydra/launcher=slurm; a job sent SIGUSR2 is checkpointed and requeued
# by submitit as on a cluster.
defaults:
  - submitit_local

_target_: hydra_plugins.diffusion_framework_launchers._launchers.LocalLauncher
timeout_min: 60
