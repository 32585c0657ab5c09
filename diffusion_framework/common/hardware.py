"""What this machine has, and the speed settings that pick from it: `auto` devices, bf16 where it is native,
and torch.compile's on-disk caches.

- `resolve_device`: training.device / eval's policy.device; `auto` is cuda if there is a GPU, else cpu.
- `native_bf16(device)`: bf16 arithmetic in hardware: a CUDA GPU that supports it, or a CPU with AMX or
  AVX512-BF16 (its /proc/cpuinfo flags, and torch's CPU capability above AVX2). Elsewhere bf16 is emulated.
- `resolve_amp` (training.amp: true | false | auto) and `resolve_precision` (policy.precision: fp32 | bf16 |
  auto): `auto` is bf16 where it is native, fp32 elsewhere; an explicit bf16 without it is kept, with a
  warning of what it measured to cost.
- `use_compile_cache()`: inductor's caches in a directory the next process finds (and a reboot keeps), so
  a later torch.compile of the same code costs less: the compiled C++/Triton kernels are loaded, and where
  inductor can cache whole graphs (the FX graph and AOTAutograd caches: not the frozen inference graphs,
  whose oneDNN-packed weights it does not pickle), those too (bench/inference.py --compile-cache).
"""
from __future__ import annotations

import logging
import os
from typing import Any

import torch

log = logging.getLogger(__name__)

BF16_CPU_FLAGS = frozenset({"amx_bf16", "avx512_bf16"})  # x86 /proc/cpuinfo flags of native bf16
NO_BF16_CAPABILITIES = frozenset({"DEFAULT", "NO AVX", "AVX2"})  # torch's CPU kernels then have no bf16 path
# what bf16 without native support measured (an AMD EPYC with AVX2 only, bench/train_step.py, bench/inference.py)
EMULATED_TRAINING_COST = "bf16 training measured 9x slower than fp32 on an AVX2-only AMD EPYC"
EMULATED_INFERENCE_COST = "DDIM-16 inference measured 1.7x slower than fp32 on an AVX2-only AMD EPYC"
CACHE_ENV = "TORCHINDUCTOR_CACHE_DIR"  # the user's choice of cache directory, left alone when set


# --- the boundary: what the CPU says about itself (tests fake these two) ---------------------------
def cpu_flags() -> frozenset[str]:
    """The CPU's feature flags from /proc/cpuinfo (empty where there is none: not Linux)."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return frozenset(line.partition(":")[2].split())
    except OSError:
        pass
    return frozenset()


def cpu_capability() -> str:
    """torch's CPU kernel level: "AVX2", "AVX512", ... (torch.backends.cpu.get_cpu_capability)."""
    return torch.backends.cpu.get_cpu_capability()


# --- devices ---------------------------------------------------------------------------------------
def resolve_device(name: str, local_rank: int = 0, key: str = "training.device") -> torch.device:
    """The device setting `key` (`name`); `auto` is this process's GPU (cuda:LOCAL_RANK under torchrun) if
    there is one, else the CPU. A GPU this machine does not have is a ValueError naming the setting."""
    if name == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ValueError(f"{key}={name!r}: expected auto, cpu, cuda or cuda:<index>") from None
    if device.type == "cuda":
        have = torch.cuda.device_count()  # 0 where there is no GPU or no driver
        if (device.index or 0) >= have:
            raise ValueError(f"{key}={name}: this machine has {have} CUDA device(s); "
                             "expected cpu, auto or one of its GPUs")
    return device


# --- bf16 ------------------------------------------------------------------------------------------
def native_bf16(device: Any) -> bool:
    """Whether `device` does bf16 arithmetic in hardware (else it is emulated, and slower than fp32)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        return bool(cpu_flags() & BF16_CPU_FLAGS) and cpu_capability() not in NO_BF16_CAPABILITIES
    return False


def _describe(device: torch.device) -> str:
    if device.type == "cpu":
        return f"this CPU (torch capability {cpu_capability()}, no AMX or AVX512-BF16)"
    return f"{device} (no native bf16)"


def amp_setting(value: Any) -> bool | str:
    """training.amp as set: True, False or "auto" (also "true"/"false" typed as strings); else ValueError."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("true", "false"):
        return text == "true"
    if text == "auto":
        return "auto"
    raise ValueError(f"training.amp={value!r}: expected true, false or auto")


def resolve_amp(setting: Any, device: Any) -> bool:
    """training.amp on `device` -> whether the training step runs under bf16 autocast. `auto`: where bf16 is
    native; an explicit true without it is kept, with a warning of its cost."""
    device = torch.device(device)
    amp = amp_setting(setting)
    if amp == "auto":
        return native_bf16(device)
    if amp and not native_bf16(device):
        log.warning("training.amp=true on %s: bf16 is emulated there and slower than fp32 (%s); "
                    "training.amp=auto picks fp32 there", _describe(device), EMULATED_TRAINING_COST)
    return amp


PRECISIONS = ("fp32", "bf16", "auto")


def resolve_precision(setting: str, device: Any, key: str = "policy.precision") -> str:
    """An inference precision setting (fp32 | bf16 | auto) on `device` -> "fp32" or "bf16". `auto`: bf16
    where it is native; an explicit bf16 without it is kept, with a warning of its cost."""
    if setting not in PRECISIONS:
        raise ValueError(f"{key}={setting!r}: expected {' or '.join(PRECISIONS)}")
    device = torch.device(device)
    if setting == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    if setting == "bf16" and not native_bf16(device):
        log.warning("%s=bf16 on %s: bf16 is emulated there and slower than fp32 (%s); %s=auto picks fp32 there",
                    key, _describe(device), EMULATED_INFERENCE_COST, key)
    return setting


# --- torch.compile's caches ------------------------------------------------------------------------
def default_compile_cache_dir() -> str:
    """~/.cache/diffusion_framework/inductor ($XDG_CACHE_HOME in place of ~/.cache where set)."""
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "diffusion_framework", "inductor")


_logged: set[str] = set()


def use_compile_cache() -> str:
    """Keep inductor's on-disk caches (compiled kernels, FX graphs, AOTAutograd's forward/backward graphs) in a
    persistent directory: $TORCHINDUCTOR_CACHE_DIR where the user set it, else `default_compile_cache_dir()`
    (set into the environment, where inductor reads it and child processes inherit it; torch's own default
    is a folder in /tmp). Call before the first compile (both compile sites do:
    DiffusionPolicy.compile_for_inference, the training workspace's prepare_loss); returns the directory
    and logs it once."""
    import torch._functorch.config as functorch_config
    import torch._inductor.config as inductor_config

    if not os.environ.get(CACHE_ENV):
        os.environ[CACHE_ENV] = default_compile_cache_dir()
    path = os.path.abspath(os.environ[CACHE_ENV])
    os.makedirs(path, exist_ok=True)
    if path not in _logged:
        _logged.add(path)
        # both caches are on by default in torch 2.14 (TORCHINDUCTOR_FX_GRAPH_CACHE=0 etc. turn them off)
        off = [name for name, on in (("FX graph", inductor_config.fx_graph_cache),
                                     ("AOTAutograd", functorch_config.enable_autograd_cache)) if not on]
        log.info("torch.compile cache: %s (set %s to move it)%s", path, CACHE_ENV,
                 f"; the {' and '.join(off)} cache is off" if off else "")
    return path
