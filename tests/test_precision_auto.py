"""The speed switches that pick themselves (diffusion_framework/common/hardware.py): training.amp=auto and
policy.precision=auto take bf16 only where the device has it natively, an explicit bf16 elsewhere warns of
its cost, policy.device=auto is cuda or cpu, and torch.compile keeps its caches where the next process
finds them. The CPU's flags are faked where they are read (`cpu_flags`, `cpu_capability`)."""
from __future__ import annotations

import json
import logging
import os

import pytest
import torch
from hydra.errors import ConfigCompositionException
from omegaconf import OmegaConf

from diffusion_framework.common import hardware
from diffusion_framework.common.checkpoint import save_checkpoint
from diffusion_framework.common.hardware import (native_bf16, resolve_amp, resolve_device, resolve_precision,
                                                 use_compile_cache)
from diffusion_framework.common.manifest import manifest_path, policy_file_path, read_manifest
from diffusion_framework.configs import compose_config
from diffusion_framework.eval.evaluate import EvalPolicyConfig, load_for_eval
from diffusion_framework.policy.loading import write_policy_file
from helpers_train import make_buffer, tiny_overrides, train_workspace
from test_policy import make_policy

AVX2_EPYC = (frozenset({"sse4_2", "avx", "avx2", "fma"}), "AVX2")
SAPPHIRE_RAPIDS = (frozenset({"avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile"}), "AVX512")
COOPER_LAKE = (frozenset({"avx2", "avx512f", "avx512_bf16"}), "AVX512")
SKYLAKE_SP = (frozenset({"avx2", "avx512f", "avx512bw"}), "AVX512")  # AVX512 without its bf16 instructions
CAPPED = (frozenset({"avx512_bf16", "amx_bf16"}), "AVX2")  # ATEN_CPU_CAPABILITY=avx2 on a bf16 CPU
NOT_LINUX = (frozenset(), "AVX2")  # no /proc/cpuinfo


@pytest.fixture
def cpu(monkeypatch):
    """cpu(FLAGS_AND_CAPABILITY): this process's CPU, as `hardware` reads it."""
    def fake(cpu: tuple[frozenset, str]) -> None:
        monkeypatch.setattr(hardware, "cpu_flags", lambda: cpu[0])
        monkeypatch.setattr(hardware, "cpu_capability", lambda: cpu[1])
    return fake


@pytest.fixture
def no_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 0)


@pytest.mark.parametrize("machine, native", [(AVX2_EPYC, False), (SAPPHIRE_RAPIDS, True), (COOPER_LAKE, True),
                                             (SKYLAKE_SP, False), (CAPPED, False), (NOT_LINUX, False)])
def test_auto_is_bf16_only_where_the_cpu_has_it(cpu, machine, native, caplog):
    cpu(machine)
    with caplog.at_level(logging.WARNING):
        assert native_bf16("cpu") is native
        assert resolve_amp("auto", "cpu") is native
        assert resolve_precision("auto", "cpu") == ("bf16" if native else "fp32")
        assert resolve_amp(False, "cpu") is False and resolve_precision("fp32", "cpu") == "fp32"
    assert not caplog.records  # auto and fp32 never warn


def test_the_real_cpu_flags_are_read():
    flags = hardware.cpu_flags()
    assert isinstance(flags, frozenset) and (not os.path.isfile("/proc/cpuinfo") or flags)
    assert hardware.cpu_capability() == torch.backends.cpu.get_cpu_capability()


def test_a_gpu_without_bf16_or_none_at_all_is_fp32(monkeypatch, no_cuda):
    assert not native_bf16("cuda") and resolve_precision("auto", "cuda") == "fp32"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: False)
    assert not native_bf16("cuda:0")
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda: True)
    assert native_bf16("cuda:0") and resolve_amp("auto", "cuda:0") is True


def test_explicit_bf16_on_an_avx2_cpu_is_kept_with_a_warning_of_its_cost(cpu, caplog):
    cpu(AVX2_EPYC)
    with caplog.at_level(logging.WARNING, logger="diffusion_framework.common.hardware"):
        assert resolve_amp(True, "cpu") is True
        assert resolve_precision("bf16", "cpu") == "bf16"
    training, inference = (r.getMessage() for r in caplog.records)
    assert "training.amp=true" in training and "9x slower than fp32" in training and "AVX2" in training
    assert "policy.precision=bf16" in inference and "1.7x slower than fp32" in inference
    caplog.clear()
    cpu(SAPPHIRE_RAPIDS)
    with caplog.at_level(logging.WARNING):
        assert resolve_amp(True, "cpu") is True and resolve_precision("bf16", "cpu") == "bf16"
    assert not caplog.records


@pytest.mark.parametrize("value, want", [("true", True), ("false", False), ("auto", "auto"), ("'True'", "True")])
def test_training_amp_takes_true_false_or_auto(value, want):
    assert compose_config("train", [f"training.amp={value}"]).training.amp == want
    assert compose_config("train").training.amp is False  # the default stays fp32


@pytest.mark.parametrize("value", ["maybe", "bf16", "''"])
def test_a_bad_training_amp_is_refused_naming_the_key(value):
    with pytest.raises(ConfigCompositionException, match=r"training\.amp=.*expected true, false or auto"):
        compose_config("train", [f"training.amp={value}"])


def test_a_bad_eval_precision_is_refused_naming_the_key(tmp_path):
    with pytest.raises(ValueError, match=r"precision='fp16': expected fp32 or bf16 or auto"):
        EvalPolicyConfig(precision="fp16")
    for entry in ("eval_real", "deploy"):  # at compose time, before a checkpoint is read or the arm moves
        with pytest.raises(ConfigCompositionException, match=r"policy\.precision='fp16': expected"):
            compose_config(entry, [f"run_dir={tmp_path}", "policy.precision=fp16"])
    with pytest.raises(ValueError, match=r"policy\.precision='fp16'"):
        load_for_eval(str(tmp_path / "never_read.ckpt"), _pcfg(precision="fp16"))
    with pytest.raises(ValueError, match=r"policy\.device=cuda:3: this machine has"):
        load_for_eval(str(tmp_path / "never_read.ckpt"), _pcfg(device="cuda:3"))


def _pcfg(**settings):
    return OmegaConf.merge(OmegaConf.structured(EvalPolicyConfig), {"num_inference_steps": 2, **settings})


def test_the_manifest_records_the_precision_training_ran_in(tmp_path, cpu, caplog):
    path = make_buffer(tmp_path / "b.zarr", n_episodes=4, seed=3)
    base = tiny_overrides([path])
    cpu(AVX2_EPYC)
    with caplog.at_level(logging.INFO):
        ws = train_workspace([*base, "training.amp=auto"], tmp_path / "fp32")
        ws.setup()
    assert ws.amp is False and read_manifest(ws.output_dir).precision == "fp32"
    assert any("in fp32 (training.amp=auto)" in r.getMessage() for r in caplog.records)
    cpu(SAPPHIRE_RAPIDS)
    ws = train_workspace([*base, "training.amp=auto"], tmp_path / "bf16")
    ws.setup()
    assert ws.amp is True and read_manifest(ws.output_dir).precision == "bf16"
    older = {k: v for k, v in json.loads(open(manifest_path(ws.output_dir)).read()).items() if k != "precision"}
    with open(manifest_path(ws.output_dir), "w") as f:  # a run from before the precision was recorded
        json.dump(older, f)
    assert read_manifest(ws.output_dir).precision is None


def test_eval_device_auto_is_cpu_without_cuda_and_is_logged(tmp_path, no_cuda, cpu, caplog):
    assert EvalPolicyConfig().device == "auto" and EvalPolicyConfig().precision == "fp32"
    assert resolve_device("auto", key="policy.device") == torch.device("cpu")
    policy, cfg = make_policy("transformer")
    ckpt = str(tmp_path / "epoch=0001.ckpt")
    cfg_dict = OmegaConf.to_container(cfg, resolve=True)
    save_checkpoint(ckpt, {"cfg": cfg_dict, "model": policy.state_dict(), "ema_model": policy.state_dict()})
    write_policy_file(policy_file_path(ckpt), policy, cfg_dict, weights="ema_model")
    cpu(AVX2_EPYC)
    with caplog.at_level(logging.INFO, logger="diffusion_framework.eval.evaluate"):
        loaded, _ = load_for_eval(ckpt, _pcfg(precision="auto"))
    assert loaded.device == torch.device("cpu") and loaded.precision == "fp32"
    assert "on cpu (policy.device=auto) in fp32 (policy.precision=auto)" in caplog.text


@pytest.fixture
def no_cache_dir_set(monkeypatch, tmp_path):
    """TORCHINDUCTOR_CACHE_DIR unset (and unset again afterwards), the home directory `tmp_path`."""
    monkeypatch.setenv(hardware.CACHE_ENV, "placeholder")  # recorded, so the test's own setting is undone
    monkeypatch.delenv(hardware.CACHE_ENV)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    return os.path.join(str(tmp_path), ".cache", "diffusion_framework", "inductor")


def test_the_compile_cache_is_persistent_unless_the_user_chose_one(no_cache_dir_set, monkeypatch, tmp_path, caplog):
    with caplog.at_level(logging.INFO, logger="diffusion_framework.common.hardware"):
        assert use_compile_cache() == no_cache_dir_set
    assert os.environ[hardware.CACHE_ENV] == no_cache_dir_set and os.path.isdir(no_cache_dir_set)
    assert f"torch.compile cache: {no_cache_dir_set}" in caplog.text
    import torch._inductor.runtime.cache_dir_utils as cache_dir_utils
    assert cache_dir_utils.cache_dir() == no_cache_dir_set  # where inductor writes
    mine = str(tmp_path / "mine")
    monkeypatch.setenv(hardware.CACHE_ENV, mine)
    assert use_compile_cache() == mine and os.environ[hardware.CACHE_ENV] == mine


def test_both_compile_sites_use_the_cache(no_cache_dir_set, tmp_path):
    policy, _ = make_policy("unet")
    policy.compile_for_inference()  # compiles on its first call, which this test does not make
    assert os.environ[hardware.CACHE_ENV] == no_cache_dir_set
    os.environ.pop(hardware.CACHE_ENV)
    path = make_buffer(tmp_path / "c.zarr", n_episodes=2, seed=4)
    ws = train_workspace([*tiny_overrides([path]), "training.compile=true"], tmp_path / "run")
    ws.prepare_loss()
    assert os.environ[hardware.CACHE_ENV] == no_cache_dir_set
