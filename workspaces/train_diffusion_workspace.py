"""Training loop of the diffusion policy: data, optimiser, EMA, validation, checkpoints, resume."""
from __future__ import annotations

import logging
import math
import os
from dataclasses import asdict
from typing import Any

import hydra
import numpy as np
import torch
from diffusers.optimization import get_scheduler
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf, open_dict
from torch.profiler import record_function
from torch.utils.data import DataLoader
from tqdm.auto import tqdm

from diffusion_framework.common.checkpoint import copy_checkpoint, load_checkpoint
from diffusion_framework.common.distributed import Distributed, GlobalBatchSampler
from diffusion_framework.common.hardware import resolve_amp, resolve_device, use_compile_cache
from diffusion_framework.common.logging import RunLogger, run_tags
from diffusion_framework.common.manifest import (ADDED_LATER, RunManifest, architecture_label, manifest_path,
                                                 policy_file_path, read_manifest, write_manifest)
from diffusion_framework.data.contract import POSITION, PWM
from diffusion_framework.data.dataset import EpisodeDataset
from diffusion_framework.model.ema import EMA
from diffusion_framework.policy.diffusion_policy import DiffusionPolicy
from diffusion_framework.policy.loading import write_policy_file
from diffusion_framework.policy.parts import make_policy
from diffusion_framework.configs import task_names_from_overrides
from workspaces.base_workspace import BaseWorkspace, get_rng_state, seed_everything, set_rng_state

log = logging.getLogger(__name__)


class PolicyLoss(torch.nn.Module):
    """The policy's training loss as a module's forward, which is what DistributedDataParallel wraps."""

    def __init__(self, policy: DiffusionPolicy):
        super().__init__()
        self.policy = policy

    def forward(self, batch: dict) -> torch.Tensor:
        return self.policy.compute_loss(batch)


class SilentLogger:
    """The run logger of ranks other than 0: rank 0 alone logs."""

    run_id = None

    def log(self, metrics: dict, step: int) -> None:
        pass

    def finish(self) -> None:
        pass


def to_device(batch: Any, device: torch.device) -> Any:
    if isinstance(batch, dict):
        return {k: to_device(v, device) for k, v in batch.items()}
    return batch.to(device, non_blocking=True)


def run_name(output_dir: str) -> str:
    """wandb name of a run: its dir under outputs/train (task/encoder-denoiser/time), else the dir name."""
    rel = os.path.relpath(output_dir, os.path.join("outputs", "train"))
    return os.path.basename(os.path.normpath(output_dir)) if rel.startswith("..") else rel


def command_line_tasks() -> list[str] | None:
    """The tasks of a `task=[a,b]` command line under Hydra, else None."""
    return task_names_from_overrides(HydraConfig.get().overrides.task) if HydraConfig.initialized() else None


def run_tasks(cfg: DictConfig) -> list[str]:
    """The tasks a run trains on: those of `task=[a,b]`, else the task's name."""
    return command_line_tasks() or [str(cfg.task.name)]


def sweep_group() -> str | None:
    """The wandb group of a Hydra multirun's jobs: its sweep dir; None outside a multirun."""
    if not HydraConfig.initialized():
        return None
    hydra_cfg = HydraConfig.get()
    return str(hydra_cfg.sweep.dir) if hydra_cfg.mode == RunMode.MULTIRUN else None


def dataset_paths(cfg: DictConfig) -> list[str]:
    """Replay buffers to train on: training.dataset_paths, else each task of `task=[a,b]`, else the task's."""
    if cfg.training.dataset_paths:
        return [str(p) for p in cfg.training.dataset_paths]
    names = command_line_tasks()
    if not names:
        return [str(cfg.task.dataset_path)]
    main = [s for s in HydraConfig.get().runtime.config_sources if s.provider == "main"][0]
    config_dir = main.path.removeprefix("file://")
    paths = []
    for name in names:
        task = OmegaConf.load(os.path.join(config_dir, "task", f"{name}.yaml"))
        if OmegaConf.to_container(task.shape_meta) != OmegaConf.to_container(cfg.task.shape_meta):
            raise ValueError(f"task={names}: conf/task/{name}.yaml has a different shape_meta; "
                             "tasks trained together must share observation and action shapes")
        paths.append(str(task.dataset_path))
    return paths


class TrainDiffusionWorkspace(BaseWorkspace):
    """`run()` trains `cfg.policy` on the task's replay buffer(s) and writes checkpoints.

    Under torchrun it is one of several processes (`self.dist`): each computes the loss on its share
    of every global batch (`dataloader.batch_size` is the global batch, so the learning rate needs no
    scaling), DistributedDataParallel averages the gradients, and rank 0 alone fits the normaliser
    (then broadcast), keeps the EMA, validates, logs and writes the run's files.
    """

    def __init__(self, cfg: DictConfig, output_dir: str | None = None,
                 choices: dict[str, str | None] | None = None):
        super().__init__(cfg, output_dir, choices)
        self.dist = Distributed.from_env()
        if self.dist.enabled:
            self._output_dir = self.dist.broadcast(self.output_dir)  # rank 0's (a timestamped dir differs)
        seed_everything(cfg.seed)
        self.device = resolve_device(cfg.training.device, self.dist.local_rank)
        self.model = make_policy(cfg.policy).to(self.device)
        if cfg.training.channels_last:  # before the EMA copy, which keeps the layout
            self.model.to(memory_format=torch.channels_last)
        self.loss = PolicyLoss(self.model)  # wrapped for DDP and torch.compile in setup(): prepare_loss()
        if self.dist.rank:
            seed_everything(cfg.seed + 1_000_003 * self.dist.rank)  # other diffusion noise on every rank
        self.rank_rng_states: list[dict] | None = None
        self.ema = EMA(self.model, **cfg.ema) if cfg.training.use_ema else None
        self.recipe = hydra.utils.instantiate(cfg.optimizer)
        self.optimizer = self.recipe.build(self.model)
        self.loader_generator = torch.Generator()
        self.lr_scheduler = None  # needs the number of batches per epoch; built in run()
        self.amp = resolve_amp(cfg.training.amp, self.device)  # auto: bf16 where the device has it natively
        log.info("training on %s (training.device=%s) in %s (training.amp=%s)", self.device, cfg.training.device,
                 "bf16 autocast" if self.amp else "fp32", cfg.training.amp)

    @property
    def eval_policy(self) -> DiffusionPolicy:
        return self.ema.model if self.ema is not None else self.model

    # --- checkpoint contents --------------------------------------------------------------
    def _register_state(self) -> None:
        self.stateful = {"model": self.model, "optimizer": self.optimizer, "lr_scheduler": self.lr_scheduler}
        if self.ema is not None:
            self.stateful["ema_model"] = self.ema.model

    def extra_state(self) -> dict[str, Any]:
        state = super().extra_state()
        state["ema_step"] = self.ema.optimization_step if self.ema is not None else None
        state["loader_generator"] = self.loader_generator.get_state()

        if self.rank_rng_states is not None:
            state["rng_per_rank"] = self.rank_rng_states
        return state

    def load_extra_state(self, payload: dict[str, Any]) -> None:
        super().load_extra_state(payload)
        if self.ema is not None:
            self.ema.optimization_step = int(payload["ema_step"])
        self.loader_generator.set_state(payload["loader_generator"])

    def load_checkpoint(self, path: str) -> dict[str, Any]:
        """Restore the run; each rank takes up its own random streams where the checkpoint has them."""
        payload = super().load_checkpoint(path)
        per_rank = payload.get("rng_per_rank") or [payload["rng"]]
        if len(per_rank) == self.dist.world_size:
            set_rng_state(per_rank[self.dist.rank])
        else:
            log.warning("%s was written by %d training processes and is resumed by %d: the run goes on, but not "
                        "bit for bit as it would have", path, len(per_rank), self.dist.world_size)
        return payload

    # --- setup ----------------------------------------------------------------------------
    def _datasets(self) -> tuple[EpisodeDataset, EpisodeDataset]:
        cfg = self.cfg
        paths = dataset_paths(cfg)
        with open_dict(cfg):
            cfg.training.dataset_paths = paths  # recorded in every checkpoint
        common = dict(
            shape_meta=OmegaConf.to_container(cfg.task.shape_meta, resolve=True),
            horizon=cfg.horizon, n_obs_steps=cfg.n_obs_steps, n_action_steps=cfg.n_action_steps,
            val_ratio=cfg.dataset.val_ratio, seed=cfg.seed,
            filters=OmegaConf.to_container(cfg.dataset.filters) if cfg.dataset.filters else None,
            max_episodes=cfg.dataset.max_episodes, in_memory=cfg.dataset.in_memory,
            image_dtype=cfg.dataset.image_dtype,
        )
        train_set = EpisodeDataset(paths, split="train", **common)
        self._check_images(train_set[0], paths)
        return train_set, EpisodeDataset(paths, split="val", **common)

    def _check_images(self, sample: dict, paths: list[str]) -> None:
        """Fail before training if the buffers' images do not have the configured size."""
        expected = self.model.encoder.image_size
        for key in self.model.encoder.rgb_keys:
            got = tuple(sample["obs"][key].shape[-2:])
            if got != expected:
                raise ValueError(f"{paths}: '{key}' images are {got[0]}x{got[1]} but task.image_size="
                                 f"{list(expected)}; set task.image_size to the recorded size")

    def _loaders(self, train_set: EpisodeDataset, val_set: EpisodeDataset) -> tuple[DataLoader, DataLoader | None]:
        cfg = self.cfg
        pin = bool(cfg.dataloader.pin_memory) and self.device.type == "cuda"
        batches = GlobalBatchSampler(len(train_set), cfg.dataloader.batch_size, self.loader_generator, self.dist,
                                     drop_last=len(train_set) > cfg.dataloader.batch_size)
        train = DataLoader(train_set, batch_sampler=batches, num_workers=cfg.dataloader.num_workers,
                           pin_memory=pin, generator=self.loader_generator)
        val = None
        if len(val_set) > 0 and self.dist.is_main:
            val = DataLoader(val_set, batch_size=cfg.val_dataloader.batch_size, shuffle=False,
                             num_workers=cfg.val_dataloader.num_workers, pin_memory=pin)
        return train, val

    def _fit_normalizer(self, train_set: EpisodeDataset) -> None:
        self.model.fit_normalizer(train_set.low_dim_windows(), mode=self.cfg.dataset.normalizer_mode)

    def _init_from(self, path: str) -> None:
        """Start from another run's weights (model + EMA); optimiser and epochs start fresh."""
        payload = load_checkpoint(path)
        try:
            self.model.load_state_dict(payload["model"])
            if self.ema is not None:
                self.ema.model.load_state_dict(payload.get("ema_model") or payload["model"])
        except RuntimeError as exc:
            raise ValueError(f"training.init_from={path}: its architecture does not match this config: {exc}") from exc

    # --- loop -----------------------------------------------------------------------------
    def train_step(self, batch: dict) -> float:
        """One gradient step; its parts are labelled for torch.profiler (bench/train_step.py --profile)."""
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.amp):
            loss = self.loss(to_device(batch, self.device))
        with record_function("backward"):
            loss.backward()
        if self.cfg.training.grad_clip_norm:
            with record_function("clip"):
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.training.grad_clip_norm, foreach=True)
        with record_function("optimizer"):
            self.optimizer.step()
            self.optimizer.zero_grad(set_to_none=True)
            if self.lr_scheduler is not None:  # None only outside run() (benchmarks)
                self.lr_scheduler.step()
        if self.ema is not None and self.dist.is_main:
            with record_function("ema"):
                self.ema.step(self.model)
        self.global_step += 1
        return self.dist.mean(loss).item()  # the global batch's loss

    @torch.no_grad()
    def validate(self, loader: DataLoader) -> dict[str, float]:
        """Val loss over the val set, and on a few batches the errors of predict_action against the
        demonstrated chunk: action MSE (RAW units, dominated by the PWM), the position error in
        metres and the gripper error in PWM units, which say more about a policy than the MSE."""
        policy = self.eval_policy.eval()
        losses, errors = [], {"val_action_mse": [], "val_position_error_m": [], "val_gripper_error_pwm": []}
        for i, batch in enumerate(loader):
            batch = to_device(batch, self.device)
            with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.amp):
                losses.append(policy.compute_loss(batch).item())
                if i < self.cfg.training.val_mse_batches:
                    diff = policy.predict_action(batch["obs"])["action_pred"].float() - batch["action"]
                    errors["val_action_mse"].append(torch.mean(diff ** 2).item())
                    errors["val_position_error_m"].append(diff[..., POSITION].norm(dim=-1).mean().item())
                    errors["val_gripper_error_pwm"].append(diff[..., PWM].abs().mean().item())
        return {"val_loss": float(np.mean(losses)), **{k: float(np.mean(v)) for k, v in errors.items()}}

    def setup(self) -> None:
        """Data, LR schedule, the starting state (resumed, initialised from a run, or fresh), manifest.json."""
        cfg = self.cfg
        self.train_set, self.val_set = self._datasets()
        self.train_loader, self.val_loader = self._loaders(self.train_set, self.val_set)
        self.lr_scheduler = get_scheduler(
            cfg.training.lr_scheduler, self.optimizer, num_warmup_steps=self.recipe.lr_warmup_steps,
            num_training_steps=self.total_steps,
        )
        self._register_state()
        resumed = self._restore_or_start()
        if self.dist.is_main:
            self._record_manifest(resumed)
        self.prepare_loss()

    def prepare_loss(self) -> None:
        """Under torchrun, wrap the loss in DistributedDataParallel, which averages the ranks' gradients;
        with training.compile, torch.compile it (the forward and, through AOTAutograd, its backward;
        the first steps compile). setup() does this; so does bench/train_step.py."""
        if self.dist.enabled:
            cuda = self.device.type == "cuda"
            self.loss = torch.nn.parallel.DistributedDataParallel(
                self.loss, device_ids=[self.device.index] if cuda else None)
        if self.cfg.training.compile:
            use_compile_cache()  # compiled graphs kept on disk for the next process
            self.loss = torch.compile(self.loss)

    def _restore_or_start(self) -> bool:
        """Resume from latest.ckpt (-> True), else start fresh, from training.init_from if set (-> False)."""
        cfg = self.cfg
        latest = self.checkpoint_path("latest")
        if cfg.training.resume and os.path.isfile(latest):
            self.load_checkpoint(latest)
            self.model.to(self.device)  # normalizer keys are rebuilt on the CPU by load_state_dict
            if self.ema is not None:
                self.ema.model.to(self.device)
            log.info("resumed from %s at epoch %d, step %d", latest, self.epoch, self.global_step)
            return True
        if cfg.training.resume:
            log.warning("training.resume=true but %s does not exist; starting fresh", latest)
        if cfg.training.init_from:
            self._init_from(cfg.training.init_from)
        if self.dist.is_main:
            self._fit_normalizer(self.train_set)
        if self.dist.enabled:  # fitted once, on rank 0
            self.model.normalizer.load_state_dict(self.dist.broadcast(self.model.normalizer.state_dict()))
            self.model.to(self.device)
        if self.ema is not None:
            self.ema.model.normalizer.load_state_dict(self.model.normalizer.state_dict())
            self.ema.model.to(self.device)
        return False

    # --- run files ------------------------------------------------------------------------
    def manifest(self) -> RunManifest:
        """What this run is: its config group choices, data, split per buffer and fitted normaliser."""
        cfg = self.cfg
        splits = [{"path": path, "train": train, "val": val} for path, train, val
                  in zip(cfg.training.dataset_paths, self.train_set.split_ids, self.val_set.split_ids)]
        normalizer = {key: {name: t.tolist() for name, t in self.model.normalizer[key].state_dict().items()}
                      for key in self.model.normalizer.keys()}
        encoder, denoiser = self.choices["encoder"], self.choices["denoiser"]
        return RunManifest(
            tasks=run_tasks(cfg), encoder=encoder, denoiser=denoiser,
            architecture=architecture_label(encoder, denoiser),
            filters=OmegaConf.to_container(cfg.dataset.filters, resolve=True) if cfg.dataset.filters else None,
            val_ratio=float(cfg.dataset.val_ratio), max_episodes=cfg.dataset.max_episodes, splits=splits,
            n_demos=sum(len(s["train"]) + len(s["val"]) for s in splits),
            operators=sorted(self.train_set.operators | self.val_set.operators),
            arrangers=sorted(self.train_set.arrangers | self.val_set.arrangers), normalizer=normalizer,
            n_obs_steps=int(cfg.n_obs_steps), horizon=int(cfg.horizon), n_action_steps=int(cfg.n_action_steps),
            image_size=[int(n) for n in cfg.task.image_size], seed=int(cfg.seed),
            precision="bf16" if self.amp else "fp32")

    def _record_manifest(self, resumed: bool) -> None:
        """Write <run dir>/manifest.json; a resumed run's manifest must stay the one it was started with."""
        manifest, path = asdict(self.manifest()), manifest_path(self.output_dir)
        if resumed and os.path.isfile(path):
            recorded = asdict(read_manifest(self.output_dir))
            changed = [k for k, v in manifest.items()
                       if recorded[k] != v and not (k in ADDED_LATER and recorded[k] is None)]
            if changed:
                raise ValueError(f"training.resume=true: this config gives other {changed} than {path} records; "
                                 "a resumed run keeps its data, split and normaliser (resume with its own overrides)")
            return
        write_manifest(self.output_dir, RunManifest(**manifest))

    def checkpoint(self, paths: str | list[str]) -> None:
        """save_checkpoint on rank 0 with every rank's random streams in it (all ranks call this)."""
        if self.dist.enabled:
            self.rank_rng_states = self.dist.all_gather(get_rng_state())
        if self.dist.is_main:
            self.save_checkpoint(paths)
        self.dist.barrier()

    def save_checkpoint(self, paths: str | list[str]) -> None:
        """The full run state and, written first so that no checkpoint lacks one, its policy file
        (config + eval weights) beside each path."""
        paths = [paths] if isinstance(paths, str) else list(paths)
        first, *others = [policy_file_path(p) for p in paths]
        write_policy_file(first, self.eval_policy, self.resolved_config(),
                          weights="ema_model" if self.ema is not None else "model")
        for path in others:
            copy_checkpoint(first, path)
        super().save_checkpoint(paths)

    @property
    def total_steps(self) -> int:
        """The run's budget in gradient steps: training.max_steps, else num_epochs whole epochs."""
        max_steps = self.cfg.training.max_steps
        return int(max_steps) if max_steps else int(self.cfg.training.num_epochs) * len(self.train_loader)

    @property
    def num_epochs(self) -> int:
        """Epochs the budget spans (the last one cut short where max_steps ends inside it)."""
        return math.ceil(self.total_steps / len(self.train_loader))

    def run(self) -> None:
        """Train for the budget (or until training.stop_after_epoch), checkpointing each epoch."""
        cfg = self.cfg
        self.setup()
        name = cfg.logging.name or run_name(self.output_dir)
        logger = RunLogger(self.output_dir, mode=cfg.logging.mode, project=cfg.logging.project, name=name,
                           config=self.resolved_config(), run_id=self.wandb_run_id,
                           group=cfg.logging.group or sweep_group(), job_type="train",
                           tags=run_tags(run_tasks(cfg), self.choices["encoder"], self.choices["denoiser"])) \
            if self.dist.is_main else SilentLogger()
        self.wandb_run_id = logger.run_id
        last_epoch = min(self.num_epochs, cfg.training.stop_after_epoch or math.inf)
        try:
            for epoch in range(self.epoch, last_epoch):
                self._run_epoch(epoch, logger)
        finally:
            logger.finish()

    def _run_epoch(self, epoch: int, logger: RunLogger) -> None:
        cfg = self.cfg
        # The batch order depends on (seed, epoch) only, so a resumed run sees the same batches.
        self.loader_generator.manual_seed(cfg.seed * 1_000_003 + epoch)
        self.model.train()
        losses = []
        snapshots = {int(s) for s in cfg.training.checkpoint_steps or ()}
        bar = tqdm(self.train_loader, desc=f"epoch {epoch + 1}/{self.num_epochs}", leave=False,
                   disable=not self.dist.is_main)
        for batch in bar:
            loss = self.train_step(batch)
            losses.append(loss)
            logger.log({"train_loss": loss, "lr": self.lr_scheduler.get_last_lr()[0]}, step=self.global_step)
            bar.set_postfix(loss=f"{loss:.4f}")
            if self.global_step in snapshots:
                self.checkpoint(self.checkpoint_path(f"step{self.global_step}"))
            if self.global_step >= self.total_steps:
                break
        self.epoch = epoch + 1
        metrics = {"epoch": self.epoch, "train_loss_epoch": float(np.mean(losses))}
        if self.val_loader is not None and self.epoch % cfg.training.val_every == 0:
            metrics.update(self.validate(self.val_loader))
        logger.log(metrics, step=self.global_step)
        if self.dist.is_main:
            log.info("epoch %d: %s", self.epoch, {k: round(v, 5) for k, v in metrics.items()})
        paths = [self.checkpoint_path("latest")]
        if self.epoch % cfg.training.checkpoint_every == 0 or self.epoch == self.num_epochs:
            paths.insert(0, self.checkpoint_path(str(self.epoch)))
        self.checkpoint(paths)
