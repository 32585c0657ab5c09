"""Training workspace: every encoder x denoiser, exact resume, fine-tuning, learning, train.py."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from hydra.errors import ConfigCompositionException

from diffusion_framework.policy.loading import load_policy
from helpers_train import (DENOISERS, ENCODERS, IMAGE_SIZE, REPO_ROOT, compose_train, make_buffer, tiny_overrides,
                           train_workspace)
from workspaces.train_diffusion_workspace import TrainDiffusionWorkspace

SHARED = ["encoder.share_rgb_model=true"]  # halves the checkpoint size in the multi-epoch tests


@pytest.fixture(scope="module")
def buffers(tmp_path_factory) -> list[str]:
    root = tmp_path_factory.mktemp("buffers")
    return [make_buffer(root / "a.zarr", n_episodes=4, seed=0), make_buffer(root / "b.zarr", n_episodes=4, seed=1)]


def run_workspace(overrides: list[str], output_dir) -> TrainDiffusionWorkspace:
    ws = train_workspace(overrides, output_dir)
    ws.run()
    return ws


def read_log(run_dir) -> list[dict]:
    with open(os.path.join(run_dir, "logs.jsonl")) as f:
        return [json.loads(line) for line in f]


@pytest.mark.parametrize("denoiser", DENOISERS)
@pytest.mark.parametrize("encoder", ENCODERS)
def test_every_pair_composes_and_takes_a_training_step(buffers, encoder, denoiser, tmp_path):
    ws = train_workspace(tiny_overrides(buffers[:1], encoder, denoiser), tmp_path)
    cfg = ws.cfg
    assert cfg.policy.encoder.backbone == encoder
    assert cfg.policy.denoiser._target_.endswith({"unet": "ConditionalUnet1D", "transformer": "TransformerDenoiser"}[denoiser])
    ws.setup()
    first_conv = ws.model.encoder.backbones[0].body.stem[0].weight
    before = first_conv.detach().clone()
    ema_before = ws.ema.model.denoiser.state_dict()
    ema_before = {k: v.clone() for k, v in ema_before.items()}
    batches = iter(ws.train_loader)
    losses = [ws.train_step(next(batches)) for _ in range(2)]  # the first step has warm-up LR 0
    assert np.isfinite(losses).all() and ws.global_step == 2
    assert not torch.equal(first_conv, before)  # gradients reach the image encoder
    assert ws.ema.model.normalizer.state_dict().keys() == ws.model.normalizer.state_dict().keys()
    after = ws.ema.model.denoiser.state_dict()
    assert any(not torch.equal(after[k], ema_before[k]) for k in after)  # EMA follows the model


def test_image_size_mismatch_is_a_clear_error(buffers, tmp_path):
    cfg = compose_train([*tiny_overrides(buffers[:1]), "task.image_size=[96,96]"])
    with pytest.raises(ValueError, match=r"'camera_0' images are 16x16 but task.image_size=\[96, 96\]"):
        TrainDiffusionWorkspace(cfg, output_dir=str(tmp_path)).setup()


def test_resume_is_exact(buffers, tmp_path):
    path = make_buffer(tmp_path / "small.zarr", n_episodes=2, seed=2)
    base = [*tiny_overrides([path]), *SHARED, "dataloader.batch_size=4", "training.num_epochs=4",
            "training.checkpoint_every=2"]
    straight = run_workspace(base, tmp_path / "straight")
    first = run_workspace([*base, "training.stop_after_epoch=2"], tmp_path / "resumed")
    assert first.epoch == 2 and sorted(os.listdir(tmp_path / "resumed" / "checkpoints")) == [
        "epoch=0002.ckpt", "epoch=0002.safetensors", "latest.ckpt", "latest.safetensors"]
    resumed = run_workspace([*base, "training.resume=true"], tmp_path / "resumed")
    assert resumed.epoch == straight.epoch == 4 and resumed.global_step == straight.global_step
    a = torch.load(straight.checkpoint_path("latest"), weights_only=False)
    b = torch.load(resumed.checkpoint_path("latest"), weights_only=False)
    for key in ("model", "ema_model"):
        assert a[key].keys() == b[key].keys()
        for name in a[key]:
            assert torch.allclose(a[key][name], b[key][name], atol=1e-6), (key, name)
    assert a["lr_scheduler"] == b["lr_scheduler"] and a["ema_step"] == b["ema_step"]
    for sa, sb in zip(a["optimizer"]["state"].values(), b["optimizer"]["state"].values()):
        assert torch.allclose(sa["exp_avg_sq"], sb["exp_avg_sq"], atol=1e-9)
    # the logged losses of epochs 3-4 agree too (the same batches, noise and crops)
    tail = [r for r in read_log(tmp_path / "straight") if r["step"] > first.global_step]
    assert tail == read_log(tmp_path / "resumed")[-len(tail):]


def test_a_budget_in_gradient_steps_ends_mid_epoch_with_snapshots(buffers, tmp_path):
    base = [*tiny_overrides(buffers[:1]), *SHARED, "training.num_epochs=99"]
    ws = run_workspace([*base, "training.max_steps=7", "training.checkpoint_steps=[3,5]"], tmp_path / "run")
    per_epoch = len(ws.train_loader)
    assert 7 % per_epoch != 0  # the budget ends inside an epoch, long before num_epochs
    assert ws.global_step == 7 and ws.epoch == ws.num_epochs == -(-7 // per_epoch) < 99
    assert ws.lr_scheduler.get_last_lr()[0] < 1e-6  # the cosine schedule spans the 7 steps, not 99 epochs
    ckpts = sorted(os.listdir(tmp_path / "run" / "checkpoints"))
    assert {"step3.ckpt", "step5.ckpt", f"epoch={ws.epoch:04d}.ckpt"} <= set(ckpts)
    assert torch.load(ws.checkpoint_path("step5"), weights_only=False)["global_step"] == 5
    again = run_workspace([*base, "training.max_steps=7", "training.checkpoint_steps=[3,5]", "training.resume=true"],
                          tmp_path / "run")
    assert again.global_step == 7  # a finished budget stays finished


def test_init_from_multi_task_refits_normalizer(buffers, tmp_path):
    base = [*tiny_overrides(buffers[:1]), *SHARED, "training.num_epochs=1"]
    source = run_workspace(base, tmp_path / "source")
    both = [*tiny_overrides(buffers), *SHARED, "training.num_epochs=1", "optimizer.lr=0",
            f"training.init_from={source.checkpoint_path('latest')}"]
    tuned = run_workspace(both, tmp_path / "tuned")
    assert tuned.epoch == 1 and tuned.global_step == len(tuned.train_loader)  # fresh epochs and steps
    assert len(tuned.train_set) > len(source.train_set)  # both buffers
    src, dst = source.model.state_dict(), tuned.model.state_dict()
    weights = [k for k in src if not k.startswith("normalizer.")]
    assert all(torch.equal(src[k], dst[k]) for k in weights)  # lr=0: still the source's weights
    assert any(not torch.equal(src[k], dst[k]) for k in src if k.startswith("normalizer."))
    step_counts = {int(s["step"]) for s in tuned.optimizer.state_dict()["state"].values()}
    assert step_counts == {tuned.global_step}  # a fresh optimiser
    assert tuned.cfg.training.dataset_paths == buffers


@pytest.mark.slow
def test_policy_learns_the_demonstrated_chunk(tmp_path):
    """Fixed seed, one 12-step demo (9 windows): the EMA policy's DDIM-10 chunks match the demo."""
    path = make_buffer(tmp_path / "one.zarr", n_episodes=1, length=12, seed=3)
    steps = 80
    overrides = [*tiny_overrides([path], "resnet18", "unet"), *SHARED, "encoder.feature_dim=32",
                 "denoiser.down_dims=[32,64]", "policy.noise_scheduler.prediction_type=sample",
                 "dataset.val_ratio=0", "dataloader.batch_size=16", "optimizer.lr=1e-3",
                 "optimizer.lr_warmup_steps=5", f"training.num_epochs={steps}"]
    ws = train_workspace(overrides, tmp_path / "run")
    ws.setup()
    assert len(ws.train_loader) == 1  # one batch per epoch: every window, in a seeded order
    demo = torch.utils.data.default_collate([ws.train_set[i] for i in range(len(ws.train_set))])
    scale = demo["action"].reshape(-1, 7).var(dim=0)  # per-dimension variance of the demo

    def chunk_error() -> float:
        """MSE of the predicted RAW chunks (B, horizon, 7) against the demo, per unit variance."""
        policy = ws.eval_policy.eval()
        pred = policy.predict_action(demo["obs"], generator=torch.Generator().manual_seed(0))["action_pred"]
        return float((((pred - demo["action"]) ** 2) / scale).mean())

    untrained = chunk_error()
    for epoch in range(steps):
        ws.loader_generator.manual_seed(epoch)
        ws.model.train()
        for batch in ws.train_loader:
            ws.train_step(batch)
    trained = chunk_error()
    assert untrained > 0.5, untrained
    assert trained < 0.2, (untrained, trained)


def test_train_py_multi_task_end_to_end(tmp_path):
    data = tmp_path / "data"
    make_buffer(data / "pick_place.zarr", n_episodes=2, seed=0, task="pick_place")
    make_buffer(data / "block_pick.zarr", n_episodes=2, seed=1, task="block_pick")
    overrides = [o for o in tiny_overrides([]) if not o.startswith("training.dataset_paths")]
    cmd = [sys.executable, os.path.join(REPO_ROOT, "train.py"), "task=[pick_place,block_pick]", *overrides,
           *SHARED, "training.num_epochs=3", "training.checkpoint_every=2", "logging.mode=offline"]
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}
    result = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    runs = list((tmp_path / "outputs" / "train" / "pick_place+block_pick" / "res18_unet").iterdir())
    assert len(runs) == 1
    ckpts = runs[0] / "checkpoints"
    assert sorted(os.listdir(ckpts)) == ["epoch=0002.ckpt", "epoch=0002.safetensors", "epoch=0003.ckpt",
                                         "epoch=0003.safetensors", "latest.ckpt", "latest.safetensors"]
    assert any((runs[0] / "wandb").iterdir())  # an offline wandb run, no login
    policy, cfg = load_policy(str(ckpts / "epoch=0003.ckpt"))
    assert list(cfg.training.dataset_paths) == ["data/pick_place.zarr", "data/block_pick.zarr"]
    assert (cfg.n_obs_steps, cfg.horizon, cfg.n_action_steps) == (2, 8, 4)
    size = (1, 2, 3, IMAGE_SIZE, IMAGE_SIZE)
    obs = {"camera_0": torch.rand(size), "camera_1": torch.rand(size),
           "state": torch.tensor([[0.4, 0.4, 0.4, 3.0, 0.0, 0.0, 500.0]] * 2)[None]}
    assert policy.predict_action(obs)["action"].shape == (1, 4, 7)
    val_rows = [r for r in read_log(runs[0]) if "val_loss" in r]
    assert [r["epoch"] for r in val_rows] == [1, 2, 3]
    for row in val_rows:  # every validation reports the policy's errors in interpretable units
        assert row["val_position_error_m"] > 0 and row["val_gripper_error_pwm"] >= 0 and row["val_action_mse"] > 0


def test_table1_ablation_preset_holds_the_four_combinations():
    from hydra import compose, initialize_config_dir

    from diffusion_framework.common.paths import CONF_DIR

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="train", overrides=["experiment=table1_ablation"], return_hydra_config=True)
        assert cfg.hydra.mode.name == "MULTIRUN"
        (key, values), = cfg.hydra.sweeper.params.items()
        combos = []
        for value in values.split(","):
            job = compose(config_name="train", overrides=["experiment=table1_ablation", f"{key}={value}"])
            combos.append((job.policy.encoder.backbone, job.policy.denoiser._target_.rsplit(".", 1)[1]))
    assert combos == [("resnet18", "ConditionalUnet1D"), ("resnet18", "TransformerDenoiser"),
                      ("resnet34", "TransformerDenoiser"), ("fpn_resnet34", "TransformerDenoiser")]


@pytest.mark.slow
def test_train_py_multirun_sweep(buffers, tmp_path):
    overrides = [o for o in tiny_overrides(buffers[:1], "resnet18", "transformer") if not o.startswith("encoder=")]
    cmd = [sys.executable, os.path.join(REPO_ROOT, "train.py"), "-m", "encoder=resnet18,resnet34", *overrides,
           *SHARED, "training.num_epochs=1", f"hydra.sweep.dir={tmp_path}/sweep"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    result = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    for arch in ("res18_transformer", "res34_transformer"):
        ckpts = tmp_path / "sweep" / "pick_place" / arch / "checkpoints"
        assert sorted(os.listdir(ckpts)) == ["epoch=0001.ckpt", "epoch=0001.safetensors", "latest.ckpt",
                                             "latest.safetensors"], arch


@pytest.mark.parametrize("override, message", [
    ("training.num_epochs=-3", r"training.num_epochs=-3: expected a whole number >= 1"),
    ("training.max_steps=0", r"training.max_steps=0: expected null or a whole number >= 1"),
    ("dataloader.batch_size=0", r"dataloader.batch_size=0: expected a whole number >= 1"),
    ("dataset.max_episodes=0", r"dataset.max_episodes=0: expected null or a whole number >= 1"),
    (f"training.device=cuda:{torch.cuda.device_count()}",  # one GPU more than this machine has
     rf"training.device=cuda:{torch.cuda.device_count()}: this machine has {torch.cuda.device_count()} CUDA device"),
])
def test_a_budget_or_device_that_cannot_train_is_refused_by_name(override, message, tmp_path):
    with pytest.raises((ConfigCompositionException, ValueError), match=message):  # the budget when composed
        TrainDiffusionWorkspace(compose_train([*tiny_overrides([str(tmp_path / "none.zarr")]), override]),
                                output_dir=str(tmp_path / "run"))
    assert not (tmp_path / "run").exists()


def test_train_py_refuses_a_nonsense_setting_before_training(buffers, tmp_path):
    """training.val_every=0 crashed after a full epoch (and its checkpoint); now nothing runs."""
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}  # what a user sees: no traceback
    result = subprocess.run([sys.executable, os.path.join(REPO_ROOT, "train.py"), *tiny_overrides(buffers[:1]),
                             "training.val_every=0", f"hydra.run.dir={tmp_path}/run"],
                            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1, result.stderr[-3000:]
    assert "training.val_every=0: expected a whole number >= 1" in result.stderr and "Traceback" not in result.stderr
    assert not (tmp_path / "run" / "checkpoints").exists()
