"""DDPM diffusion policy: observation encoder + denoiser + noise scheduler + normalizer.

Inputs and outputs are RAW (unnormalised, rotation-vector form). Internally, poses are learned in
a 6-D continuous rotation representation (`rotation_6d=True`) and everything is normalised by the
`LinearNormalizer` stored in this module's state dict. With `relative_position=True` the chunk's
positions are learned as offsets from the end-effector position of the last observation step, so
a chunk always starts where the arm is, whatever the images suggest. The 6-D rotation's components
lie in [-1, 1] already; `rotation_normalization="identity"` keeps them so instead of stretching
their (often tiny) ranges to [-1, 1], as Diffusion Policy does.
"""
from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Mapping

import numpy as np
import torch
import torch._inductor.config as inductor_config
import torch.nn.functional as F
from diffusers import DDIMScheduler, DDPMScheduler, DPMSolverMultistepScheduler, UniPCMultistepScheduler
from torch import nn
from torch.profiler import record_function

from diffusion_framework.common.rotation import rot6d_to_rotvec, rotvec_to_rot6d
from diffusion_framework.data.contract import ACTION_DIM, POSITION, PWM, ROTATION
from diffusion_framework.data.normalizer import LinearNormalizer
from diffusion_framework.data.obs import check_obs_keys, images_to_float
from diffusion_framework.model.encoders import ObsEncoder

POSE_KEY = "robot_eef_pose"
SCHEDULERS = {"ddpm": DDPMScheduler, "ddim": DDIMScheduler, "dpmsolver++": DPMSolverMultistepScheduler,
              "unipc": UniPCMultistepScheduler}
POSE_9D = slice(0, 9)  # of the 10-D learning pose: xyz, 6-D rotation, PWM
ROTATION_6D_DIMS = slice(POSITION.stop, POSE_9D.stop)
LEARNING_DIM = POSE_9D.stop + 1  # then the PWM


def compiled_frozen(fn: Callable) -> Callable:
    """`fn` torch.compile'd, compiling (on its first calls) with inductor's `freezing` on: a config
    patch around each call, as inductor reads it when it compiles (torch.compile's
    `options={"freezing": True}` measured no faster than no freezing at all in bench/inference.py)."""
    compiled = torch.compile(fn)

    @functools.wraps(fn)
    def call(*args, **kwargs):
        with inductor_config.patch(freezing=True):
            return compiled(*args, **kwargs)
    return call


def pose_pwm_to_learning(x: torch.Tensor) -> torch.Tensor:
    """(..., 7) pose (rotation vector) + PWM -> (..., 10) pose with 6-D rotation + PWM."""
    return torch.cat([x[..., POSITION], rotvec_to_rot6d(x[..., ROTATION]), x[..., PWM:]], dim=-1)


def learning_to_pose_pwm(x: torch.Tensor) -> torch.Tensor:
    """(..., 10) -> (..., 7); inverse of `pose_pwm_to_learning`."""
    return torch.cat([x[..., POSITION], rot6d_to_rotvec(x[..., ROTATION_6D_DIMS]), x[..., POSE_9D.stop:]], dim=-1)


class DiffusionPolicy(nn.Module):
    """Maps an observation window (B, To, ...) to an action chunk (B, horizon, action_dim)."""

    def __init__(
        self,
        shape_meta: Mapping,
        image_size: tuple[int, int],
        encoder: Callable[..., ObsEncoder],
        denoiser: Callable[..., nn.Module],
        noise_scheduler: DDPMScheduler,
        horizon: int,
        n_obs_steps: int,
        n_action_steps: int,
        rotation_6d: bool = True,
        inference_scheduler: str = "ddim",
        num_inference_steps: int = 10,
        relative_position: bool = False,
        rotation_normalization: str = "limits",
    ):
        super().__init__()
        if rotation_normalization not in ("limits", "identity"):
            raise ValueError(f"policy.rotation_normalization={rotation_normalization!r}; expected 'limits' or 'identity'")
        if n_obs_steps - 1 + n_action_steps > horizon:
            raise ValueError(
                f"n_obs_steps - 1 + n_action_steps = {n_obs_steps - 1 + n_action_steps} exceeds "
                f"horizon={horizon}; the executed actions must lie inside the predicted horizon"
            )
        self.horizon, self.n_obs_steps, self.n_action_steps = horizon, n_obs_steps, n_action_steps
        self.rotation_6d = rotation_6d
        self.rotation_normalization = rotation_normalization
        self.action_dim = int(shape_meta["action"]["shape"][0])
        obs_meta = {k: dict(v) for k, v in shape_meta["obs"].items()}
        self.low_dim_keys = [k for k, m in obs_meta.items() if m["type"] == "low_dim"]
        pose_keys = [k for k in self.low_dim_keys if list(obs_meta[k].get("keys", []))[:1] == [POSE_KEY]]
        self.rotated_keys = set()
        if rotation_6d:
            if self.action_dim != ACTION_DIM:
                raise ValueError(
                    f"rotation_6d needs 7-D pose+PWM actions; shape_meta.action.shape={self.action_dim}"
                )
            for key in pose_keys:
                if int(obs_meta[key]["shape"][0]) == ACTION_DIM:
                    self.rotated_keys.add(key)
                    obs_meta[key]["shape"] = [LEARNING_DIM]
        self.relative_position = relative_position
        self.pose_obs_key = pose_keys[0] if pose_keys else None
        if relative_position and self.pose_obs_key is None:
            raise ValueError(f"relative_position needs a low_dim observation whose keys start with {POSE_KEY!r} "
                             f"(the arm's position); shape_meta.obs has low_dim {self.low_dim_keys}")
        learning_meta = {"obs": obs_meta, "action": {"shape": [self.learning_action_dim]}}
        self.encoder = encoder(shape_meta=learning_meta, image_size=image_size)
        self.denoiser = denoiser(
            input_dim=self.learning_action_dim, cond_dim=self.encoder.out_dim,
            horizon=horizon, n_obs_steps=n_obs_steps,
        )
        self.normalizer = LinearNormalizer()
        self.noise_scheduler = noise_scheduler
        self.set_noise_scheduler(inference_scheduler, num_inference_steps)
        self.precision = "fp32"
        self.compiled = False

    @property
    def learning_action_dim(self) -> int:
        return LEARNING_DIM if self.rotation_6d else self.action_dim

    @property
    def device(self) -> torch.device:
        return next(self.parameters()).device

    # --- representation and normalisation -------------------------------------------------
    def _to_learning(self, key: str, x: torch.Tensor) -> torch.Tensor:
        rotated = key in self.rotated_keys or (key == "action" and self.rotation_6d)
        return pose_pwm_to_learning(x) if rotated else x

    def _shift_positions(self, action: torch.Tensor, obs: Mapping, sign: float) -> torch.Tensor:
        """`action` with `sign` x the arm's RAW position at the last observation step added to its xyz
        (on the action's device); unchanged unless relative_position."""
        if not self.relative_position:
            return action
        arm = torch.as_tensor(obs[self.pose_obs_key], dtype=action.dtype, device=action.device)[:, -1:, POSITION]
        return torch.cat([action[..., POSITION] + sign * arm, action[..., POSITION.stop:]], dim=-1)

    def _actions_to_frame(self, action: torch.Tensor, obs: Mapping) -> torch.Tensor:
        """RAW actions -> the frame they are learned in (positions relative to the arm, or as they are)."""
        return self._shift_positions(action, obs, -1.0)

    def _actions_from_frame(self, action: torch.Tensor, obs: Mapping) -> torch.Tensor:
        """Inverse of `_actions_to_frame`."""
        return self._shift_positions(action, obs, 1.0)

    def fit_normalizer(self, data: Mapping[str, np.ndarray | torch.Tensor], mode: str = "limits") -> None:
        """Fit on RAW training windows: "action" (W, horizon, action_dim) and every low-dim obs key
        (W, n_obs_steps, dim). Flat rows (N, dim) are accepted too, except with relative_position,
        whose action offsets only exist per window."""
        missing = [k for k in ["action", *self.low_dim_keys] if k not in data]
        if missing:
            raise KeyError(f"fit_normalizer: missing {missing}; got {sorted(data)}")
        tensors = {k: torch.as_tensor(np.asarray(data[k]), dtype=torch.float32) for k in ["action", *self.low_dim_keys]}
        if tensors["action"].ndim == 3:
            tensors["action"] = self._actions_to_frame(tensors["action"], tensors)
        elif self.relative_position:
            raise ValueError("fit_normalizer: relative_position needs windows, action (W, horizon, dim) and "
                             f"{self.pose_obs_key!r} (W, n_obs_steps, dim); got action {tuple(tensors['action'].shape)}")
        learning = {k: self._to_learning(k, v.reshape(-1, v.shape[-1])) for k, v in tensors.items()}
        self.normalizer.fit(learning, mode=mode)
        if self.rotation_normalization == "identity":
            for key in learning:
                if key in self.rotated_keys or (key == "action" and self.rotation_6d):
                    self.normalizer[key].pass_through(ROTATION_6D_DIMS)
        self.normalizer.to(self.device)

    def _prepare_obs(self, obs: Mapping) -> dict[str, torch.Tensor]:
        """RAW obs dict (B, To, ...) -> tensors on this device with low-dim keys normalised.

        Images may come as float in [0, 1] or as uint8 in 0..255 (scaled here, on the device).
        """
        check_obs_keys(obs, self.encoder.rgb_keys + self.low_dim_keys, "the policy's observation")
        out = {}
        for key in self.encoder.rgb_keys + self.low_dim_keys:
            x = torch.as_tensor(obs[key], device=self.device)
            x = images_to_float(x) if x.dtype == torch.uint8 else x.to(torch.float32)
            if x.ndim < 3 or x.shape[1] != self.n_obs_steps:
                raise ValueError(
                    f"obs[{key!r}] has shape {tuple(x.shape)}; expected (B, n_obs_steps={self.n_obs_steps}, ...)"
                )
            if key in self.low_dim_keys:
                x = self.normalizer[key].normalize(self._to_learning(key, x))
            out[key] = x
        return out

    def encode_obs(self, obs: Mapping) -> torch.Tensor:
        """RAW obs dict (B, To, ...) -> condition (B, To, encoder.out_dim)."""
        return self.encoder(self._prepare_obs(obs))

    # --- training -------------------------------------------------------------------------
    def compute_loss(self, batch: Mapping) -> torch.Tensor:
        """Denoising loss on a batch {"obs": {...}, "action": (B, horizon, action_dim)} (RAW).
        Its parts are labelled for torch.profiler (bench/train_step.py --profile)."""
        with record_function("encoder"):
            cond = self.encode_obs(batch["obs"])
        with record_function("loss"):
            return self._denoising_loss(cond, batch)

    def _denoising_loss(self, cond: torch.Tensor, batch: Mapping) -> torch.Tensor:
        action = torch.as_tensor(batch["action"], dtype=torch.float32, device=self.device)
        if action.shape[1:] != (self.horizon, self.action_dim):
            raise ValueError(
                f"batch['action'] has shape {tuple(action.shape)}; expected (B, {self.horizon}, {self.action_dim})"
            )
        x0 = self.normalizer["action"].normalize(self._to_learning("action", self._actions_to_frame(action, batch["obs"])))
        noise = torch.randn_like(x0)
        sched = self.noise_scheduler
        t = torch.randint(0, sched.config.num_train_timesteps, (x0.shape[0],), device=x0.device)
        noisy = sched.add_noise(x0, noise, t)
        with record_function("denoiser"):
            pred = self.denoiser(noisy, t, cond)
        kind = sched.config.prediction_type
        if kind == "epsilon":
            target = noise
        elif kind == "sample":
            target = x0
        elif kind == "v_prediction":
            target = sched.get_velocity(x0, noise, t)
        else:
            raise ValueError(f"noise_scheduler.prediction_type={kind!r} is not supported")
        return F.mse_loss(pred.float(), target)

    # --- inference ------------------------------------------------------------------------
    def set_noise_scheduler(self, kind: str = "ddim", num_inference_steps: int = 10) -> None:
        """Choose the sampler used by `predict_action` (one of SCHEDULERS) and its number of steps."""
        if kind not in SCHEDULERS:
            raise ValueError(f"noise scheduler kind={kind!r}; expected one of {sorted(SCHEDULERS)}")
        n_train = self.noise_scheduler.config.num_train_timesteps
        if not 1 <= int(num_inference_steps) <= n_train:
            raise ValueError(f"num_inference_steps={num_inference_steps}; expected 1..{n_train}")
        scheduler = SCHEDULERS[kind].from_config(self.noise_scheduler.config)
        scheduler.set_timesteps(int(num_inference_steps))
        self.inference_kind, self.num_inference_steps = kind, int(num_inference_steps)
        self.inference_scheduler = scheduler
        self._sampler_takes_generator = "generator" in inspect.signature(scheduler.step).parameters

    def set_precision(self, precision: str) -> None:
        """The arithmetic of `predict_action`: "fp32", or "bf16" (the encoder's and denoiser's weights
        stored in bfloat16 and run under autocast; the normaliser and the sampler stay fp32), or "auto"
        (bf16 where this policy's device has it natively, else fp32: common/hardware.py). For
        inference only, and one way: a bf16 policy is not trained further. Fast only on CPUs with
        AMX or AVX512-BF16 and on GPUs (bench/inference.py --precision bf16)."""
        if precision not in ("fp32", "bf16", "auto"):
            raise ValueError(f"policy precision={precision!r}; expected 'fp32', 'bf16' or 'auto'")
        if precision == "auto":
            from diffusion_framework.common.hardware import native_bf16
            precision = "bf16" if native_bf16(self.device) else "fp32"
        if self.compiled and precision != self.precision:
            raise ValueError("this policy is compiled with its weights in it; set the precision before compiling")
        if self.precision == "bf16" and precision == "fp32":
            raise ValueError("this policy's weights are bf16 already; load it again for fp32")
        if precision == "bf16":
            self.encoder.to(torch.bfloat16)
            self.denoiser.to(torch.bfloat16)
        self.precision = precision

    def compile_for_inference(self) -> None:
        """torch.compile the two parts `predict_action` runs, the encoder and the denoiser's step. The same
        actions within float tolerance. The first call compiles, and a new batch size compiles again;
        compile last, after loading and `set_precision` (eval_real.py policy.compile=true;
        bench/inference.py --compile). The state dict keeps its keys.

        In fp32 the weights stay inputs of the graphs, so inductor's caches on disk (common/hardware.py
        use_compile_cache) serve the next process and the next checkpoint of the architecture: measured
        on the 2-core AVX2 EPYC at paper size (Res18/UNet, DDIM-16, 1 thread), the first call 102 s with
        an empty cache and 6.7 s with a warm one, at the speed of frozen graphs (751-769 against 712-779 ms,
        eager 839 ms). bf16 on a CPU freezes the weights into the graphs (inductor's `freezing`, which
        pre-packs them for oneDNN: the gain measured on AMX), which that cache cannot hold: there every
        process compiles its graphs again (43 s warm, 105 s cold in fp32 at paper size)."""
        from diffusion_framework.common.hardware import use_compile_cache
        use_compile_cache()
        compiled = compiled_frozen if self.precision == "bf16" and self.device.type == "cpu" else torch.compile
        self.encoder.forward = compiled(self.encoder.forward)
        self.denoiser.denoise = compiled(self.denoiser.denoise)
        self.compiled = True

    @torch.inference_mode()
    def predict_action(self, obs: Mapping, generator: torch.Generator | None = None) -> dict[str, torch.Tensor]:
        """RAW obs (B, To, ...) -> {"action": (B, n_action_steps, 7), "action_pred": (B, horizon, 7)}.

        Index k of "action" is meant for the control step after obs step To-1+k, i.e. the
        first action is for the next step. The encoder and the denoiser's observation-dependent
        part run once; only the rest of the denoiser loops.
        """
        with torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.precision == "bf16"):
            action_pred = self._sample(obs, generator).float()
        action_pred = self.normalizer["action"].unnormalize(action_pred)
        if self.rotation_6d:
            action_pred = learning_to_pose_pwm(action_pred)
        action_pred = self._actions_from_frame(action_pred, obs)
        start = self.n_obs_steps - 1
        return {"action": action_pred[:, start : start + self.n_action_steps], "action_pred": action_pred}

    def _sample(self, obs: Mapping, generator: torch.Generator | None) -> torch.Tensor:
        """The sampler's loop: a normalised trajectory (B, horizon, learning_action_dim)."""
        with record_function("encoder"):  # the parts are labelled for bench/inference.py --profile
            cond = self.encode_obs(obs)
        with record_function("condition"):
            condition = self.denoiser.prepare_condition(cond)
        shape = (cond.shape[0], self.horizon, self.learning_action_dim)
        trajectory = torch.randn(shape, generator=generator, device=self.device)
        sched = self.inference_scheduler
        sched.set_timesteps(self.num_inference_steps)  # multistep samplers keep state within one chunk
        noise = {"generator": generator} if self._sampler_takes_generator else {}
        for t in sched.timesteps:
            with record_function("denoiser step"):
                model_output = self.denoiser.denoise(trajectory, t.to(self.device), condition)
            with record_function("sampler step"):
                trajectory = sched.step(model_output.float(), t, trajectory, **noise).prev_sample
        return trajectory
