"""hydra-submitit-launcher's launchers with run dirs that survive requeueing (conf/hydra/launcher/slurm*.yaml).

submitit requeues a timed-out or preempted job by pickling what the launcher's `checkpoint()`
returns (the launcher and the job's arguments) and calling the launcher anew in the requeued
process; SLURM's own requeue (`--requeue`: node failure) reruns the first pickle. Either way every
attempt of a job comes through `__call__`, which gives it

- the sweep dir resolved once, when the sweep was submitted (its `${now:}` is not evaluated again),
- a run dir of its own: the configured subdir plus the job's number (without it the jobs of a
  `seed=0,1` sweep share one <task>/<encoder>-<denoiser> dir),
- `training.resume=true`: the workspace takes up <run dir>/checkpoints/latest.ckpt where there is
  one and starts fresh where there is none (a first attempt), so a requeued job, or the same sweep
  launched again with its `hydra.sweep.dir`, goes on where it stopped.

A job of several tasks (`hydra.launcher.tasks_per_node=4 hydra.launcher.gpus_per_node=4`, or
`nodes` > 1) is one training over all of them: each task is a rank of one torch.distributed group
(what torchrun would set up: RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR = the job's first node),
and they share the job's run dir, where rank 0 writes.
"""
from __future__ import annotations

from typing import Any, Sequence

import submitit
from hydra.core.utils import JobReturn
from omegaconf import OmegaConf

# A job process unpickles this module's launcher first, then the ConfigStore it carries: what train.py
# imports before Hydra starts comes first here too (the typed schemas, the run-dir resolver df_task_tag).
import diffusion_framework.configs  # noqa: E402, F401

from hydra_plugins.hydra_submitit_launcher import submitit_launcher


class RequeueableJobs:
    """Mixed into a submitit launcher: the overrides above, after each job's own."""

    def launch(self, job_overrides: Sequence[Sequence[str]], initial_job_idx: int) -> Sequence[JobReturn]:
        sweep = self.config.hydra.sweep
        self.sweep_dir = str(sweep.dir)  # pickled with the launcher, so every attempt of a job sees this value
        self.subdir = OmegaConf.to_container(sweep, resolve=False)["subdir"]  # resolved in each job
        return super().launch(job_overrides, initial_job_idx)

    def __call__(self, sweep_overrides: list[str], job_dir_key: str, job_num: int, job_id: str,
                 singleton_state: dict) -> Any:
        pinned = [f"hydra.sweep.dir='{self.sweep_dir}'", f"hydra.sweep.subdir='{self.subdir}/{job_num}'",
                  "training.resume=true"]
        join_the_jobs_ranks()
        return super().__call__([*sweep_overrides, *pinned], job_dir_key, job_num, job_id, singleton_state)


def join_the_jobs_ranks() -> None:
    """Make this job's tasks, where it has several, the ranks of one training (`Distributed.from_env`).

    Each task sees every GPU of its node (CUDA_VISIBLE_DEVICES is left alone) and takes the one of its
    local rank. The rendezvous port is drawn from the job id, so a requeued job meets on the same one.
    """
    if submitit.JobEnvironment().num_tasks > 1:
        submitit.helpers.TorchDistributedEnvironment().export(set_cuda_visible_devices=False, overwrite=True)


class SlurmLauncher(RequeueableJobs, submitit_launcher.SlurmLauncher):
    pass


class LocalLauncher(RequeueableJobs, submitit_launcher.LocalLauncher):
    pass
