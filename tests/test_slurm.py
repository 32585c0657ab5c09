"""`python train.py -m hydra/launcher=slurm_local ...`: the slurm preset's jobs under submitit's local
executor. Each job of a sweep trains in a run dir of its own under the sweep dir it was given; the
same command launched again resumes every job there; and a job that submitit requeues (the signal
SLURM sends before a time limit or a preemption, here sent by the test) comes back in the same run
dir and goes on from its latest.ckpt. hydra/launcher=slurm itself is run up to sbatch."""
from __future__ import annotations

import glob
import json
import os
import subprocess
import sys
import time

import pytest
import torch
from submitit.local.local import LocalJobEnvironment

from helpers_train import REPO_ROOT, make_buffer, tiny_overrides

CHECKPOINTS = ["epoch=0002.ckpt", "epoch=0002.safetensors", "latest.ckpt", "latest.safetensors"]


@pytest.fixture(scope="module")
def buffer(tmp_path_factory) -> str:
    return make_buffer(tmp_path_factory.mktemp("slurm") / "a.zarr", n_episodes=4, seed=0)


def sweep_command(sweep_dir, buffer: str, *overrides: str) -> list[str]:
    return [sys.executable, "train.py", "-m", "hydra/launcher=slurm_local", *tiny_overrides([buffer]), *overrides,
            f"hydra.sweep.dir={sweep_dir}"]


def start(command: list[str]) -> subprocess.Popen:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    return subprocess.Popen(command, cwd=REPO_ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def finish(proc: subprocess.Popen) -> None:
    out, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, out[-4000:]


def latest_epoch(run_dir) -> int:
    return torch.load(os.path.join(run_dir, "checkpoints", "latest.ckpt"), weights_only=False)["epoch"]


def logged_epochs(run_dir) -> list[int]:
    with open(os.path.join(run_dir, "logs.jsonl")) as f:
        return [r["epoch"] for r in map(json.loads, f) if "epoch" in r]


def read(path) -> str:
    with open(path) as f:
        return f.read()


def test_a_sweeps_jobs_keep_their_own_run_dirs_and_the_same_command_resumes_them(buffer, tmp_path):
    sweep = tmp_path / "sweep"
    command = sweep_command(sweep, buffer, "seed=0,1")
    finish(start(command))
    # The sweep dir asked for, and nothing timestamped in it: a run dir per job, by job number.
    assert sorted(os.listdir(sweep)) == [".submitit", "multirun.yaml", "pick_place"]
    assert len(glob.glob(str(sweep / ".submitit" / "*_0_result.pkl"))) == 2  # submitit's files, by job id
    runs = sweep / "pick_place" / "res18_unet"
    assert sorted(os.listdir(runs)) == ["0", "1"]
    for num, seed in ((0, 0), (1, 1)):
        run = runs / str(num)
        assert sorted(os.listdir(run / "checkpoints")) == CHECKPOINTS
        assert json.loads(read(run / "manifest.json"))["seed"] == seed
        assert "does not exist; starting fresh" in read(run / "train.log")  # resume=true, first attempt
    stamps = {num: os.path.getmtime(runs / str(num) / "checkpoints" / "latest.ckpt") for num in (0, 1)}

    finish(start(command))  # launched again: each job resumes its run, which is complete, in its own dir
    assert sorted(os.listdir(runs)) == ["0", "1"]
    for num in (0, 1):
        run = runs / str(num)
        assert f"resumed from {run}/checkpoints/latest.ckpt at epoch 2" in read(run / "train.log")
        assert os.path.getmtime(run / "checkpoints" / "latest.ckpt") == stamps[num]  # nothing trained again
        assert logged_epochs(run) == [1, 2]


def test_a_job_of_two_tasks_is_one_training_over_two_ranks(buffer, tmp_path):
    """hydra.launcher.tasks_per_node=2 (on a cluster with gpus_per_node=2): the job's two tasks join one
    process group, as torchrun's processes do, and write one run."""
    sweep = tmp_path / "sweep"
    finish(start(sweep_command(sweep, buffer, "hydra.launcher.tasks_per_node=2", "dataloader.batch_size=8")))
    assert len(glob.glob(str(sweep / ".submitit" / "*_result.pkl"))) == 2  # a result per task
    runs = sweep / "pick_place" / "res18_unet"
    assert os.listdir(runs) == ["0"]
    assert sorted(os.listdir(runs / "0" / "checkpoints")) == CHECKPOINTS
    payload = torch.load(runs / "0" / "checkpoints" / "latest.ckpt", weights_only=False)
    assert len(payload["rng_per_rank"]) == 2 and payload["epoch"] == 2  # two ranks, each with its random streams
    assert logged_epochs(runs / "0") == [1, 2]  # written once, by rank 0


def test_a_local_job_runs_when_its_controller_starts_before_the_launcher_has_made_its_files(tmp_path, monkeypatch):
    """The race behind a flake of the sweep test in full test runs: submitit's local executor starts a
    job's controller, and only then (it needs the controller's pid, the job id) moves the job's pickle
    in, making the job's folder where the folder is per job (.submitit/%j/); the controller opens the
    job's logs at once. Here the launcher is made slow at that point, as a busy machine makes it."""
    import submitit
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf
    from submitit.local import local

    from diffusion_framework.common.paths import CONF_DIR

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="train", return_hydra_config=True,
                      overrides=["hydra/launcher=slurm_local", f"hydra.sweep.dir={tmp_path / 'sweep'}"])
    folder = OmegaConf.select(cfg, "hydra.launcher.submitit_folder")
    start_controller = local.start_controller

    def slow_launcher(*args, **kwargs):
        controller = start_controller(*args, **kwargs)
        time.sleep(3)  # long enough for the controller to start and open its logs
        return controller

    monkeypatch.setattr(local, "start_controller", slow_launcher)
    executor = submitit.LocalExecutor(folder=folder)
    executor.update_parameters(timeout_min=1)
    assert executor.submit(pow, 2, 5).result() == 32


def task_pid(controller_pid: int) -> int:
    """The training process that submitit's local controller (its pid is the job id) runs."""
    with open(f"/proc/{controller_pid}/task/{controller_pid}/children") as f:
        children = [int(pid) for pid in f.read().split()]
    assert len(children) == 1, children
    return children[0]


def test_a_job_submitit_requeues_comes_back_in_its_run_dir_and_resumes(buffer, tmp_path):
    sweep, epochs = tmp_path / "sweep", 4
    proc = start(sweep_command(sweep, buffer, f"training.num_epochs={epochs}"))
    run = sweep / "pick_place" / "res18_unet" / "0"
    deadline = time.monotonic() + 300
    while not (run / "checkpoints" / "latest.ckpt").exists():  # epoch 1 is done
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0][-4000:]
        time.sleep(0.1)
    (submitted,) = glob.glob(str(sweep / ".submitit" / "*_submitted.pkl"))
    job_id = os.path.basename(submitted).split("_")[0]
    # What submitit's controller sends a job ahead of its time limit, and SLURM ahead of a
    # preemption: submitit's handler pickles the launcher's checkpoint() and requeues the job.
    os.kill(task_pid(int(job_id)), LocalJobEnvironment._usr_sig())
    finish(proc)

    submitit_log = read(sweep / ".submitit" / f"{job_id}_0_log.out")
    assert "this job is preempted" in submitit_log and "Requeued job" in submitit_log
    assert os.listdir(run.parent) == ["0"]  # the requeued job came back to its run dir
    log = read(run / "train.log")
    resumed = [line for line in log.splitlines() if "resumed from" in line]
    assert len(resumed) == 1 and f"{run}/checkpoints/latest.ckpt" in resumed[0], log[-3000:]
    assert 1 <= int(resumed[0].split(" at epoch ")[1].split(",")[0]) < epochs
    assert logged_epochs(run) == list(range(1, epochs + 1))  # the epoch count went on, no epoch twice
    assert latest_epoch(run) == epochs


def test_the_slurm_preset_submits_a_requeueable_array(buffer, tmp_path):
    """hydra/launcher=slurm up to sbatch (a stand-in that keeps the script): the preset's values are
    ones submitit takes, and the job array asks for requeueing and the warning signal."""
    bin_dir, script = tmp_path / "bin", tmp_path / "sbatch_script.sh"
    bin_dir.mkdir()
    (bin_dir / "srun").write_text("#!/bin/sh\n")
    (bin_dir / "sbatch").write_text(f'#!/bin/sh\ncat "$1" > {script}\necho "Submitted batch job 4242"\n')
    for tool in ("srun", "sbatch"):
        os.chmod(bin_dir / tool, 0o755)
    command = [c.replace("slurm_local", "slurm") for c in sweep_command(tmp_path / "sweep", buffer, "seed=0,1")]
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.Popen([*command, "hydra.launcher.partition=gpu"], cwd=REPO_ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 120
        while not script.exists():  # then it waits for the jobs, which this stand-in never runs
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()[0][-4000:]
            time.sleep(0.1)
        time.sleep(0.5)  # the stand-in has finished writing
    finally:
        proc.kill()
        proc.communicate()
    sbatch = set(read(script).splitlines())
    assert {"#SBATCH --requeue", "#SBATCH --signal=USR2@120", "#SBATCH --partition=gpu", "#SBATCH --time=1440",
            "#SBATCH --gpus-per-node=1", "#SBATCH --cpus-per-task=8", "#SBATCH --mem=64GB",
            "#SBATCH --array=0-1%2"} <= sbatch, sorted(sbatch)
