"""A self-describing run: manifest.json and the safetensors policy file beside each checkpoint."""
import json
import os
import shutil

import pytest
import torch
from helpers_eval import eval_overrides, make_tiny_run
from helpers_train import make_buffer, tiny_overrides, train_workspace

from diffusion_framework.common.checkpoint import CheckpointError
from diffusion_framework.configs import compose_config
from diffusion_framework.common.manifest import (ManifestError, manifest_path, policy_file_path, read_manifest,
                                                 run_dir_of)
from diffusion_framework.data.dataset import select_episodes
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.policy.loading import build_policy, load_policy, read_policy_config

FILTERED = ["dataset.filters={case:[0]}", "dataset.val_ratio=0.34", "training.num_epochs=1"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One epoch on two buffers of 6 episodes, of which the case-0 ones (3 each) are trained on."""
    root = tmp_path_factory.mktemp("manifest_run")
    buffers = [make_buffer(root / f"{name}.zarr", n_episodes=6, seed=i) for i, name in enumerate("ab")]
    ws = train_workspace([*tiny_overrides(buffers, "resnet18", "transformer"), *FILTERED], root / "run")
    ws.run()
    return ws, buffers


def test_the_manifest_records_choices_split_demos_and_normalizer(run):
    ws, buffers = run
    manifest = read_manifest(ws.output_dir)
    assert (manifest.tasks, manifest.encoder, manifest.denoiser, manifest.architecture) == (
        ["pick_place"], "resnet18", "transformer", "Res18/TF")
    assert manifest.filters == {"case": [0]} and manifest.max_episodes is None
    assert [s["path"] for s in manifest.splits] == buffers
    for split, path in zip(manifest.splits, buffers):
        with ReplayBuffer.open(path, mode="r") as rb:
            chosen = select_episodes(rb.episode_metas(), {"case": [0]})
        assert chosen == [0, 2, 4] and not set(split["train"]) & set(split["val"])
        assert sorted(split["train"] + split["val"]) == chosen and len(split["val"]) == 1
    assert manifest.n_demos == 6 and manifest.operators == ["synth"] and manifest.arrangers == ["zoe"]
    assert (manifest.n_obs_steps, manifest.horizon, manifest.n_action_steps, manifest.image_size, manifest.seed) == (
        2, 8, 4, [16, 16], 42)
    state = ws.eval_policy.normalizer.state_dict()
    assert {f"params.{key}.{name}": torch.tensor(values) for key, stats in manifest.normalizer.items()
            for name, values in stats.items()}.keys() == state.keys()
    for key, stats in manifest.normalizer.items():
        for name, values in stats.items():
            assert torch.equal(torch.tensor(values, dtype=torch.float32), state[f"params.{key}.{name}"])


def test_a_resumed_run_keeps_its_manifest_and_refuses_another_split(tmp_path):
    path = make_buffer(tmp_path / "b.zarr", n_episodes=4, seed=5)
    base = [*tiny_overrides([path]), "training.num_epochs=2"]
    train_workspace([*base, "training.stop_after_epoch=1"], tmp_path / "run").run()
    before = open(manifest_path(tmp_path / "run")).read()
    train_workspace([*base, "training.resume=true"], tmp_path / "run").run()
    assert open(manifest_path(tmp_path / "run")).read() == before
    with pytest.raises(ValueError, match=r"training.resume=true: this config gives other \['val_ratio', 'splits'\]"):
        train_workspace([*base, "training.resume=true", "dataset.val_ratio=0.5"], tmp_path / "run").setup()
    older = {k: v for k, v in json.loads(before).items() if k != "arrangers"}  # a run from before arrangers were kept
    with open(manifest_path(tmp_path / "run"), "w") as f:
        json.dump(older, f)
    assert read_manifest(tmp_path / "run").arrangers is None
    train_workspace([*base, "training.resume=true"], tmp_path / "run").setup()  # still resumes


def test_the_policy_file_gives_the_ema_policy_of_the_checkpoint(run):
    ws, _ = run
    ckpt = ws.checkpoint_path("latest")
    payload = torch.load(ckpt, weights_only=False)
    reference, _ = build_policy(payload["cfg"], payload["ema_model"], "cpu")
    loaded, cfg = load_policy(ckpt)
    assert cfg == read_policy_config(policy_file_path(ckpt)) and cfg.horizon == 8
    batch = next(iter(ws.val_loader))["obs"]
    a = reference.predict_action(batch, generator=torch.Generator().manual_seed(3))["action_pred"]
    b = loaded.predict_action(batch, generator=torch.Generator().manual_seed(3))["action_pred"]
    assert torch.equal(a, b)
    raw, _ = load_policy(ckpt, use_ema=False)
    assert not torch.equal(raw.denoiser.head.weight, loaded.denoiser.head.weight)  # the raw weights differ


@pytest.mark.parametrize("damage, expected", [
    (lambda data: data[: len(data) // 2], r"it looks truncated: \d+ of the \d+ bytes its header lists"),
    (lambda data: b"", r"it is empty \(0 bytes\)"),
    (lambda data: b"\xff" * 4096, r"it is not a safetensors file"),
])
def test_an_unreadable_policy_file_names_the_file_and_what_is_wrong(run, tmp_path, damage, expected):
    ws, _ = run
    good = policy_file_path(ws.checkpoint_path("latest"))
    bad = tmp_path / "checkpoints" / "bad.safetensors"
    bad.parent.mkdir()
    bad.write_bytes(damage(open(good, "rb").read()))
    with pytest.raises(CheckpointError, match=f"policy file '{bad}' cannot be read: {expected}"):
        load_policy(str(tmp_path / "checkpoints" / "bad.ckpt"))
    with pytest.raises(FileNotFoundError, match="policy file .*none.safetensors' does not exist"):
        load_policy(str(tmp_path / "none.ckpt"))


def test_a_bad_manifest_names_the_file_and_the_key(run, tmp_path):
    ws, _ = run
    data = json.load(open(manifest_path(ws.output_dir)))
    for edit, expected in [(lambda d: d.pop("n_demos"), "lacks key 'n_demos'"),
                           (lambda d: d.update(n_demos="six"), "key 'n_demos' is 'six', expected int"),
                           (lambda d: d.update(splits=[{"path": "a"}]), "key 'splits' entry 0")]:
        broken = dict(data)
        edit(broken)
        json.dump(broken, open(manifest_path(tmp_path), "w"))
        with pytest.raises(ManifestError, match=f"manifest '{manifest_path(tmp_path)}'.*{expected}"):
            read_manifest(tmp_path)
    open(manifest_path(tmp_path), "w").write('{"tasks": [')
    with pytest.raises(ManifestError, match="cannot be read as JSON"):
        read_manifest(tmp_path)
    with pytest.raises(FileNotFoundError, match="manifest .* does not exist"):
        read_manifest(tmp_path / "elsewhere")


def test_the_eval_report_describes_the_run_from_its_manifest_without_the_training_data(tmp_path):
    from diffusion_framework.eval.evaluate import evaluate

    run_dir = make_tiny_run(tmp_path, n_epochs=1)
    shutil.rmtree(tmp_path / "synthetic.zarr")  # the demo count no longer needs the buffers
    ckpt = os.path.join(run_dir, "checkpoints", "epoch=0001.ckpt")
    assert run_dir_of(ckpt) == os.path.abspath(run_dir)
    eval_dir = str(tmp_path / "eval")
    overrides = eval_overrides("null", eval_dir, cases="[0]", n_trials=1, **{"rollout.record_video": "false"})
    summary = evaluate(compose_config("eval_real", [*overrides, f"checkpoints=['{ckpt}']"]))
    assert (summary["task"], summary["architecture"], summary["n_demos"]) == ("pick_place", "Res18/UNet", 4)
    assert summary["operators"] == ["synth"] and summary["arrangers"] == ["zoe"]  # who collected them, from the manifest
    assert "(Res18/UNet, trained on 4 demos teleoperated by synth, scenes arranged by zoe)" in \
        open(os.path.join(eval_dir, "report.md")).read()
    assert os.path.realpath(os.path.join(eval_dir, "best.safetensors")) == os.path.realpath(policy_file_path(ckpt))
