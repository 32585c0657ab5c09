# `python train.py -m` sweeps as a SLURM job array (hydra-submitit-launcher: pip install -e '.[slurm]').
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=gpu encoder=resnet18,fpn_resnet34 denoiser=unet,transformer
#   python train.py -m hydra/launcher=slurm hydra.launcher.partition=gpu hydra.launcher.timeout_min=240 seed=0,1,2
# Each job trains in <sweep dir>/<task>/<encoder>-<denoiser>/<job number>, with training.resume=true
# whatever the command line says (hydra_plugins/diffusion_framework_launchers/_launchers.py): a job
# that times out or is preempted is requeued by submitit and resumes its own run dir from
# checkpoints/latest.ckpt (losing at most the epoch it was in); a first attempt starts fresh.
# A sweep stopped for good (max_num_timeout used up, a crash) goes on by launching the same command
# again with the sweep dir it printed: `... hydra.sweep.dir=outputs/train/multirun/<time>`;
# finished jobs resume at their last epoch and end at once.
# submitit's files (sbatch script, pickles, each job's stdout/stderr): <sweep dir>/.submitit/<job id>/
defaults:
  - submitit_slurm

_target_: hydra_plugins.diffusion_framework_launchers._launchers.SlurmLauncher
partition: null           # the cluster's; required on most: hydra.launcher.partition=<name>
timeout_min: 1440         # per attempt; a longer run is requeued at the limit and resumes
max_num_timeout: 20       # requeues after a timeout (preemptions are requeued without limit)
signal_delay_s: 120       # submitit's warning before the limit: it requeues then, the epoch in progress is lost
nodes: 1
tasks_per_node: 1         # training processes per node; several are one DDP run (set gpus_per_node to match)
gpus_per_node: 1
cpus_per_task: 8          # DataLoader workers (dataloader.num_workers: 4, val: 2) plus the training process
mem_gb: 64                # the replay buffers are held in memory (dataset.in_memory: true)
additional_parameters:
  requeue: true           # sbatch --requeue: the job may be requeued (by SLURM after a node failure or a
                          # preemption, by submitit's `scontrol requeue`) also where the cluster's default,
                          # JobRequeue=0, is not to
