"""The training loop's typed settings: train.yaml's `training:`, `dataset:`, `dataloader:` and `val_dataloader:`.

conf/train.yaml starts each block from its schema here (registered by `diffusion_framework.configs`), so a
default is written only here, a misspelt key or a value of the wrong type (`num_epochs=0.5`) is an error
when the config is composed, and so is a value out of range (`configs.validate` runs these checks).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, List, Optional, Union

from diffusion_framework.common.checks import COUNT, COUNT_OR_NULL, FRACTION, INDEX, POSITIVE_OR_NULL, check, fail
from diffusion_framework.common.hardware import amp_setting


@dataclass
class TrainingConfig:
    """`training.*`: the budget, the step, validation, checkpoints, and where a run starts from."""

    device: str = "auto"                   # auto: cuda if available, else cpu
    num_epochs: int = 600
    max_steps: Optional[int] = None        # a budget in gradient steps instead (the last epoch is cut short there)
    stop_after_epoch: Optional[int] = None  # end this invocation early (time-boxed jobs); resume later
    lr_scheduler: str = "cosine"
    grad_clip_norm: Optional[float] = 1.0  # null: no clipping
    # bf16 autocast on the training device: true | false | auto (bf16 where the device has it natively: a GPU
    # with bf16, a CPU with AMX/AVX512-BF16; else fp32). Emulated bf16 is slow (an AVX2-only CPU: 9x,
    # bench/train_step.py); the log and manifest.json say what was used. The default stays false until a
    # learning comparison of bf16 against fp32 training shows auto loses nothing (issue 28)
    amp: Union[bool, str] = False
    # the encoder's image convolutions in NHWC layout (GPUs' tensor cores; same results)
    channels_last: bool = False
    # torch.compile the training step's loss and its backward (same results; compiles at start)
    compile: bool = False
    use_ema: bool = True
    val_every: int = 1                     # epochs
    val_mse_batches: int = 1               # batches of val action MSE (predict_action vs. ground truth)
    checkpoint_every: int = 50             # epochs; checkpoints/epoch=0050.ckpt, plus latest.ckpt every epoch
    # also at these gradient steps: checkpoints/step<N>.ckpt (learning curves)
    checkpoint_steps: List[int] = field(default_factory=list)
    resume: bool = False                   # continue from <run dir>/checkpoints/latest.ckpt
    init_from: Optional[str] = None        # checkpoint whose model + EMA weights start this run
    dataset_paths: Optional[List[str]] = None  # list of replay buffers; default: the task's (or tasks') dataset_path

    def __post_init__(self) -> None:
        check(self, COUNT, "num_epochs", "val_every", "checkpoint_every")
        check(self, COUNT_OR_NULL, "max_steps", "stop_after_epoch")
        check(self, POSITIVE_OR_NULL, "grad_clip_norm")
        check(self, INDEX, "val_mse_batches")
        if not all(step >= 1 for step in self.checkpoint_steps):
            fail("checkpoint_steps", self.checkpoint_steps, "gradient steps >= 1")
        try:
            amp_setting(self.amp)
        except ValueError:
            fail("amp", self.amp, "true, false or auto")


@dataclass
class DatasetConfig:
    """`dataset.*`: which episodes train (and validate), and how their frames are read."""

    val_ratio: float = 0.05
    # e.g. {operator: [alice], case: [0, 1], camera_setup: [fixed]} (Any: OmegaConf cannot merge a mapping onto
    # a typed Optional[Dict] that is null)
    filters: Any = None
    # per buffer, after the filters: a seeded subset (nested: 60 of them are among 120's)
    max_episodes: Optional[int] = None
    in_memory: bool = True
    # images cross the DataLoader as uint8; the policy scales them to [0, 1] on its device
    image_dtype: str = "uint8"
    normalizer_mode: str = "limits"

    def __post_init__(self) -> None:
        check(self, FRACTION, "val_ratio")
        check(self, COUNT_OR_NULL, "max_episodes")


@dataclass
class ValDataLoaderConfig:
    """`val_dataloader.*`: the validation batches (pinned memory as `dataloader.pin_memory`)."""

    batch_size: int = 64
    num_workers: int = 2

    def __post_init__(self) -> None:
        check(self, COUNT, "batch_size")
        check(self, INDEX, "num_workers")


@dataclass
class DataLoaderConfig(ValDataLoaderConfig):
    """`dataloader.*`: the training batches; `batch_size` is the global batch (all ranks together)."""

    num_workers: int = 4
    pin_memory: bool = True
