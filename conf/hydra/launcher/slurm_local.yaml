# The slurm preset's jobs on this machine, without SLURM (submitit's local executor: one process per
# job, all at once): to try a sweep, and what tests/test_slurm.py runs.
#   python train.py -m hydra/launcher=slurm_local seed=0,1
# Same run dirs and resume as hydra/launcher=slurm; a job sent SIGUSR2 is checkpointed and requeued
# by submitit as on a cluster.
defaults:
  - submitit_local

_target_: hydra_plugins.diffusion_framework_launchers._launchers.LocalLauncher
timeout_min: 60
# submitit's files side by side, named by job id (<sweep dir>/.submitit/<job id>_0_log.out, ...), not in
# a folder per job (.submitit/%j/, the slurm preset's): submitit's local executor makes a job's folder
# only after starting the job's controller (the folder is named by the controller's pid, the job id),
# and the controller opens the job's logs in it at once; one that got there first, on a busy machine,
# died with no log at all (UncompletedJobError: "No output/error stream produced"). This folder
# exists before any job starts.
submitit_folder: ${hydra.sweep.dir}/.submitit
