"""A shared policy file or checkpoint is data: loading one never runs code it carries (issue 25, items 1-2)."""
import json
import os
import pickle
import shutil
import subprocess
import sys

import hydra
import pytest
import torch
from helpers_eval import eval_overrides, shared_tiny_run
from helpers_train import REPO_ROOT, tiny_overrides, train_workspace
from omegaconf import OmegaConf
from safetensors.torch import load_file, save_file

from diffusion_framework.common.checkpoint import CheckpointError, load_checkpoint
from diffusion_framework.common.manifest import policy_file_path
from diffusion_framework.configs import compose_config
from diffusion_framework.policy.loading import load_policy
from diffusion_framework.policy.parts import PolicyConfigError, make_policy


class RunsAShellCommand:
    """A pickle payload: unpickling it runs `touch <marker>`."""

    def __init__(self, marker: str):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return shared_tiny_run(tmp_path_factory)


def copied_run(run_dir: str, dest) -> str:
    """A labmate's copy of the tiny run: its checkpoints dir and manifest."""
    shutil.copytree(run_dir, dest, ignore=shutil.ignore_patterns("*.zarr", "wandb"))
    return os.fspath(dest)


def edit_policy_file(ckpt: str, edit) -> None:
    """Rewrite the policy file beside `ckpt` with its config changed by `edit(config)` (in place)."""
    path = policy_file_path(ckpt)
    state = load_file(path)
    with open(path, "rb") as f:
        header = json.loads(f.read(int.from_bytes(f.read(8), "little")))
    config = json.loads(header["__metadata__"]["config"])
    edit(config)
    save_file(state, path, metadata={**header["__metadata__"], "config": json.dumps(config)})


def the_issue_s_exploit(marker: str, pickle_path: str):
    """The reported attack: two extra encoder keys that hydra.utils.instantiate would call (write a
    protocol-0 pickle, then torch.load it with weights_only=False)."""
    payload = f"cposix\nsystem\n(Vtouch {marker}\ntR."

    def edit(config):
        config["policy"]["encoder"]["a_write"] = {"_target_": "pathlib.Path.write_text", "data": payload,
                                                   "self": {"_target_": "pathlib.Path", "_args_": [pickle_path]}}
        config["policy"]["encoder"]["b_load"] = {"_target_": "torch.load", "f": pickle_path, "weights_only": False}
    return edit


def test_a_policy_file_whose_config_names_code_is_refused_by_key_and_runs_nothing(run_dir, tmp_path):
    run = copied_run(run_dir, tmp_path / "shared")
    ckpt = os.path.join(run, "checkpoints", "latest.ckpt")
    marker, pickle_path = tmp_path / "ran", tmp_path / "payload.pkl"
    edit_policy_file(ckpt, the_issue_s_exploit(str(marker), str(pickle_path)))
    with pytest.raises(PolicyConfigError, match=r"policy\.encoder: unknown keys \['a_write', 'b_load'\]"):
        load_policy(ckpt)
    assert not marker.exists() and not pickle_path.exists()


def test_the_exploit_under_eval_real_stops_before_any_trial(run_dir, tmp_path):
    run = copied_run(run_dir, tmp_path / "shared")
    marker, pickle_path = tmp_path / "ran", tmp_path / "payload.pkl"
    for name in os.listdir(os.path.join(run, "checkpoints")):
        if name.endswith(".ckpt"):
            edit_policy_file(os.path.join(run, "checkpoints", name), the_issue_s_exploit(str(marker), str(pickle_path)))
    result = subprocess.run([sys.executable, "eval_real.py", "env=sim", *eval_overrides(run, str(tmp_path / "eval"))],
                            cwd=REPO_ROOT, capture_output=True, text=True, timeout=600)
    assert result.returncode != 0
    assert "unknown keys ['a_write', 'b_load']" in result.stdout + result.stderr
    assert not marker.exists() and not pickle_path.exists()


@pytest.mark.parametrize("edit, message", [
    (lambda c: c["policy"]["denoiser"].update(_target_="os.system"),
     r"policy\.denoiser\._target_='os\.system': expected one of"),
    (lambda c: c["policy"].update(_target_="builtins.exec"), r"policy\._target_='builtins\.exec'"),
    (lambda c: c["policy"]["noise_scheduler"].update(num_train_timesteps={"_target_": "os.getcwd"}),
     r"policy\.noise_scheduler\.num_train_timesteps=\{'_target_': 'os\.getcwd'\}: expected int"),
    (lambda c: c["policy"]["encoder"].update(pool=["avg"]), r"policy\.encoder\.pool=\['avg'\]: expected str"),
    (lambda c: c["policy"].update(horizon="${oc.env:HOME}"), r"policy\.horizon='\$\{oc\.env:HOME\}' is an interpolation"),
    (lambda c: c["policy"].update(extra_head=True), r"policy: unknown keys \['extra_head'\] for DiffusionPolicy"),
])
def test_anything_but_our_classes_and_their_typed_arguments_is_refused(run_dir, tmp_path, edit, message):
    run = copied_run(run_dir, tmp_path / "shared")
    ckpt = os.path.join(run, "checkpoints", "latest.ckpt")
    edit_policy_file(ckpt, edit)
    with pytest.raises(PolicyConfigError, match=message):
        load_policy(ckpt)


def test_a_stored_pretrained_path_is_never_followed(run_dir, tmp_path):
    run = copied_run(run_dir, tmp_path / "shared")
    ckpt = os.path.join(run, "checkpoints", "latest.ckpt")
    edit_policy_file(ckpt, lambda c: c["policy"]["encoder"].update(pretrained_path="/etc/passwd"))
    policy, cfg = load_policy(ckpt)  # loads: the trained weights replace any pretrained ones
    assert cfg.policy.encoder.pretrained_path == "/etc/passwd" and not policy.training


def test_the_training_config_builds_through_the_same_checks(tmp_path):
    cfg = compose_config("train", tiny_overrides([str(tmp_path / "unused.zarr")]))
    policy_cfg = OmegaConf.to_container(cfg.policy, resolve=True)
    assert make_policy(policy_cfg).horizon == cfg.horizon
    policy_cfg["encoder"]["_target_"] = "torchvision.models.resnet18"
    with pytest.raises(PolicyConfigError, match=r"policy\.encoder\._target_='torchvision\.models\.resnet18'"):
        make_policy(policy_cfg)


@pytest.mark.parametrize("encoder, denoiser", [("resnet18", "unet"), ("fpn_resnet34", "transformer")])
def test_the_builder_gives_the_weights_hydra_instantiate_gave(tmp_path, encoder, denoiser):
    """Same classes, arguments and order of construction: a seeded run starts from the same weights as
    before the builder (so no learning figure moves)."""
    cfg = compose_config("train", tiny_overrides([str(tmp_path / "unused.zarr")], encoder, denoiser))
    torch.manual_seed(0)
    reference = hydra.utils.instantiate(cfg.policy).state_dict()
    torch.manual_seed(0)
    built = make_policy(cfg.policy).state_dict()
    assert reference.keys() == built.keys() and all(torch.equal(reference[k], built[k]) for k in reference)


def pickled_checkpoint(path, marker) -> str:
    """A `.ckpt` that is a pickle payload beside real-looking keys."""
    torch.save({"cfg": {}, "model": RunsAShellCommand(str(marker)), "epoch": 1}, path)
    return os.fspath(path)


def test_a_pickle_payload_checkpoint_is_refused_naming_what_it_calls(tmp_path):
    marker = tmp_path / "ran"
    path = pickled_checkpoint(tmp_path / "evil.ckpt", marker)
    with pytest.raises(CheckpointError, match=r"evil\.ckpt' is refused: it names \['posix\.system'\]"):
        load_checkpoint(path)
    assert not marker.exists()


def test_a_bare_pickle_is_not_a_checkpoint_and_is_never_unpickled(tmp_path):
    marker, path = tmp_path / "ran", tmp_path / "bare.ckpt"
    path.write_bytes(pickle.dumps({"cfg": {}, "model": RunsAShellCommand(str(marker))}))
    with pytest.raises(CheckpointError, match=r"cannot be read: it is not a torch checkpoint \(a zip archive\)"):
        load_checkpoint(path)
    assert not marker.exists()


def test_raw_weights_init_from_and_resume_refuse_a_pickle_payload(run_dir, tmp_path):
    marker = tmp_path / "ran"
    run = copied_run(run_dir, tmp_path / "shared")
    evil = pickled_checkpoint(os.path.join(run, "checkpoints", "latest.ckpt"), marker)
    with pytest.raises(CheckpointError, match="is refused"):  # policy.use_ema=false reads the full checkpoint
        load_policy(evil, use_ema=False)
    buffer = os.path.join(os.path.dirname(run_dir), "synthetic.zarr")
    with pytest.raises(CheckpointError, match="is refused"):
        train_workspace([*tiny_overrides([buffer]), f"training.init_from={evil}"], tmp_path / "new").setup()
    with pytest.raises(CheckpointError, match="is refused"):
        train_workspace([*tiny_overrides([buffer]), "training.resume=true"], run).setup()
    assert not marker.exists()


def test_our_own_checkpoints_load_without_unpickling_code(run_dir):
    payload = load_checkpoint(os.path.join(run_dir, "checkpoints", "latest.ckpt"))
    assert {"cfg", "rng", "model", "optimizer", "ema_model"} <= set(payload)
    assert payload["rng"]["numpy"][1].dtype.name == "uint32"  # the RNG state's array, allowed by name
