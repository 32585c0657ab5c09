"""Training over several processes: `torchrun --nproc_per_node=2 train.py ...` with the gloo backend
on this CPU finishes, writes one run, resumes exactly, and learns what one process with the same
global batch learns."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch

from diffusion_framework.common.distributed import Distributed, GlobalBatchSampler
from helpers_train import REPO_ROOT, make_buffer, tiny_overrides


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def train(run_dir, overrides: list[str], processes: int) -> None:
    launch = [sys.executable, "-m", "torch.distributed.run", f"--nproc_per_node={processes}",
              f"--master_port={free_port()}"] if processes > 1 else [sys.executable]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "WANDB_MODE": "disabled"}
    proc = subprocess.run([*launch, "train.py", *overrides, f"hydra.run.dir={run_dir}"], cwd=REPO_ROOT, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def losses(run_dir) -> np.ndarray:
    with open(os.path.join(run_dir, "logs.jsonl")) as f:
        return np.array([r["train_loss"] for r in map(json.loads, f) if "train_loss" in r])


@pytest.fixture(scope="module")
def config(tmp_path_factory) -> list[str]:
    path = make_buffer(tmp_path_factory.mktemp("ddp") / "a.zarr", n_episodes=6, seed=0)
    return [*tiny_overrides([path]), "dataloader.batch_size=8", "training.num_epochs=6", "training.checkpoint_every=3",
            "seed=0"]


def batches(dist: Distributed) -> list[list[int]]:
    """The index batches of one epoch, as the training loader draws them (seed 3, global batch 8)."""
    g = torch.Generator().manual_seed(3)
    loader = torch.utils.data.DataLoader(range(21), generator=g,
                                         batch_sampler=GlobalBatchSampler(21, 8, g, dist, drop_last=False))
    return [b.tolist() for b in loader]


def test_the_ranks_share_out_exactly_the_batches_one_process_draws():
    one = batches(Distributed())
    before = torch.utils.data.DataLoader(range(21), batch_size=8, shuffle=True,
                                         generator=torch.Generator().manual_seed(3))
    assert one == [b.tolist() for b in before]  # one process: the batches it always drew
    shares = [batches(Distributed(rank=r, world_size=2)) for r in range(2)]
    for whole, a, b in zip(one, *shares):
        assert sorted(a + b) == sorted(whole) and len(a) == len(b) or len(whole) < 8
    with pytest.raises(ValueError, match="batch_size=9 .* divisible by the 2 training processes"):
        GlobalBatchSampler(21, 9, torch.Generator(), Distributed(rank=0, world_size=2), drop_last=True)


@pytest.mark.slow
def test_two_gloo_processes_train_one_run_that_loads_resumes_exactly_and_matches_one_process(config, tmp_path):
    from diffusion_framework.policy.loading import load_policy

    train(tmp_path / "ddp", config, processes=2)
    run = tmp_path / "ddp"
    assert sorted(os.listdir(run / "checkpoints")) == ["epoch=0003.ckpt", "epoch=0003.safetensors", "epoch=0006.ckpt",
                                                       "epoch=0006.safetensors", "latest.ckpt", "latest.safetensors"]
    policy, _ = load_policy(str(run / "checkpoints" / "latest.safetensors"))
    assert sum(p.numel() for p in policy.parameters()) > 0
    payload = torch.load(run / "checkpoints" / "latest.ckpt", weights_only=False)
    assert len(payload["rng_per_rank"]) == 2  # each rank's random streams, for an exact resume

    # stopped after epoch 3 and resumed with two processes: the very same weights as straight through
    train(tmp_path / "resumed", [*config, "training.stop_after_epoch=3"], processes=2)
    train(tmp_path / "resumed", [*config, "training.resume=true"], processes=2)
    resumed = torch.load(tmp_path / "resumed" / "checkpoints" / "latest.ckpt", weights_only=False)
    for key in ("model", "ema_model"):
        for name, value in payload[key].items():
            assert torch.allclose(value, resumed[key][name], atol=1e-6), (key, name)
    assert np.allclose(losses(run), losses(tmp_path / "resumed")[-len(losses(run)):])

    # one process, the same global batch: the same batches, other diffusion noise on rank 1's half
    train(tmp_path / "single", config, processes=1)
    two, one = losses(run), losses(tmp_path / "single")
    assert len(two) == len(one) and two[0] == pytest.approx(one[0], rel=0.25)
    late = slice(len(one) // 2, None)  # after the warm-up: the curves agree to within 20% on average
    assert abs(two[late].mean() - one[late].mean()) / one[late].mean() < 0.2
