"""Checkpoint files: atomic writes, and unreadable files named with what is wrong with them."""
import os

import pytest
import torch

from diffusion_framework.common.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from diffusion_framework.policy.loading import load_policy


@pytest.fixture
def good(tmp_path):
    return save_checkpoint(tmp_path / "good.ckpt", {"cfg": {"a": 1}, "model": {"w": torch.zeros(2000)}})


def test_a_good_checkpoint_round_trips(good):
    payload = load_checkpoint(good)
    assert payload["cfg"] == {"a": 1} and torch.equal(payload["model"]["w"], torch.zeros(2000))
    assert [f for f in os.listdir(os.path.dirname(good)) if f.startswith(".tmp-")] == []


@pytest.mark.parametrize("damage, expected", [
    (lambda data: data[: len(data) // 2], r"it looks truncated: a zip archive cut short at \d+ bytes"),
    (lambda data: b"", r"it is empty \(0 bytes\)"),
    (lambda data: os.urandom(4096), r"it is not a torch checkpoint \(a zip archive\); its first bytes are"),
])
def test_an_unreadable_checkpoint_names_the_file_and_what_is_wrong(good, tmp_path, damage, expected):
    bad = tmp_path / "bad.ckpt"
    bad.write_bytes(damage(open(good, "rb").read()))
    with pytest.raises(CheckpointError, match=f"checkpoint '{bad}' cannot be read: {expected}"):
        load_checkpoint(bad)
    with pytest.raises(CheckpointError, match="bad.ckpt"):  # the raw weights' loader says the same
        load_policy(str(bad), use_ema=False)


def test_missing_keys_and_files_are_named(tmp_path, good):
    with pytest.raises(KeyError, match=r"lacks keys \['rng'\]"):
        load_checkpoint(good, required=("cfg", "rng"))
    with pytest.raises(FileNotFoundError, match="nowhere.ckpt"):
        load_checkpoint(tmp_path / "nowhere.ckpt")
