"""DiffusionPolicy and load_policy on synthetic tensors (no dataset)."""
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from diffusion_framework.common.checkpoint import save_checkpoint
from diffusion_framework.policy.diffusion_policy import learning_to_pose_pwm, pose_pwm_to_learning
from diffusion_framework.common.manifest import policy_file_path
from diffusion_framework.policy.loading import load_policy, write_policy_file
from diffusion_framework.policy import parts
from helpers_train import IMAGE_SIZE, compose_train, tiny_overrides

B, TO, HORIZON, N_ACT = 2, 2, 8, 4


def raw_actions(n: int, rng: np.random.Generator) -> np.ndarray:
    pos = rng.uniform(0.2, 0.6, (n, 3))
    rotvec = np.array([2.2, 0.0, 0.0]) + rng.uniform(-0.3, 0.3, (n, 3))
    pwm = rng.uniform(200, 1000, (n, 1))
    return np.concatenate([pos, rotvec, pwm], axis=1).astype(np.float32)


def make_policy(denoiser: str = "transformer", extra: list[str] = ()):
    cfg = compose_train([*tiny_overrides(["unused.zarr"], "resnet18", denoiser), *extra])
    policy = parts.make_policy(cfg.policy)
    rng = np.random.default_rng(0)
    policy.fit_normalizer({"action": raw_actions(200, rng), "state": raw_actions(200, rng)})
    return policy, cfg


def obs_batch(seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    return {
        "camera_0": torch.rand(B, TO, 3, IMAGE_SIZE, IMAGE_SIZE, generator=g),
        "camera_1": torch.rand(B, TO, 3, IMAGE_SIZE, IMAGE_SIZE, generator=g),
        "state": torch.from_numpy(raw_actions(B * TO, rng).reshape(B, TO, 7)),
    }


def test_learning_representation_round_trip():
    x = torch.from_numpy(raw_actions(50, np.random.default_rng(1)))
    y = pose_pwm_to_learning(x)
    assert y.shape == (50, 10)
    assert torch.equal(y[:, :3], x[:, :3]) and torch.equal(y[:, 9], x[:, 6])  # position and PWM as they were
    assert torch.allclose(learning_to_pose_pwm(y), x, atol=1e-5)


@pytest.mark.parametrize("denoiser", ["unet", "transformer"])
def test_predict_action_returns_raw_chunks(denoiser):
    policy, _ = make_policy(denoiser)
    policy.eval()
    out = policy.predict_action(obs_batch(), generator=torch.Generator().manual_seed(0))
    assert out["action"].shape == (B, N_ACT, 7) and out["action_pred"].shape == (B, HORIZON, 7)
    assert torch.equal(out["action"], out["action_pred"][:, TO - 1 : TO - 1 + N_ACT])
    pred = out["action_pred"]
    # clipped samples unnormalise into the fitted RAW ranges (positions in metres, PWM 200..1000)
    assert pred[..., :3].min() >= 0.2 - 1e-3 and pred[..., :3].max() <= 0.6 + 1e-3
    assert pred[..., 6].min() >= 200 - 1 and pred[..., 6].max() <= 1000 + 1
    loss = policy.train().compute_loss({"obs": obs_batch(), "action": pred})
    assert loss.ndim == 0 and torch.isfinite(loss)


def test_uint8_images_are_scaled_like_float_images():
    policy, _ = make_policy()
    policy.eval()
    obs = obs_batch()
    as_uint8 = {k: (v * 255).round().to(torch.uint8) if k.startswith("camera_") else v for k, v in obs.items()}
    as_float = {k: v.float() / 255 if k.startswith("camera_") else v for k, v in as_uint8.items()}
    assert torch.equal(policy.encode_obs(as_uint8), policy.encode_obs(as_float))
    assert not torch.equal(policy.encode_obs(as_uint8), policy.encode_obs({**as_uint8, "camera_0": as_uint8["camera_0"].float()}))


SCHEDULER_CLASSES = {"ddpm": "DDPMScheduler", "ddim": "DDIMScheduler", "dpmsolver++": "DPMSolverMultistepScheduler",
                     "unipc": "UniPCMultistepScheduler"}


@pytest.mark.parametrize("kind,steps", [("ddpm", 100), ("ddim", 16), ("ddim", 10), ("ddpm", 5), ("dpmsolver++", 5),
                                        ("unipc", 5)])
def test_noise_scheduler_choice_and_single_encoder_pass(kind, steps):
    policy, _ = make_policy()
    policy.eval().set_noise_scheduler(kind, steps)
    calls = {"encoder": 0, "prepare_condition": 0, "denoise": 0}
    policy.encoder.register_forward_hook(lambda *a: calls.__setitem__("encoder", calls["encoder"] + 1))
    for name in ("prepare_condition", "denoise"):
        method = getattr(policy.denoiser, name)
        setattr(policy.denoiser, name, lambda *a, _m=method, _n=name: (calls.__setitem__(_n, calls[_n] + 1), _m(*a))[1])
    for _ in range(2):  # a multistep sampler starts afresh for every chunk
        out = policy.predict_action(obs_batch())
        assert torch.isfinite(out["action_pred"]).all()
    assert calls == {"encoder": 2, "prepare_condition": 2, "denoise": 2 * steps}
    assert type(policy.inference_scheduler).__name__ == SCHEDULER_CLASSES[kind]


@pytest.mark.parametrize("denoiser", ["transformer", "unet"])
def test_bf16_inference_stays_close_to_fp32(denoiser):
    """bf16 inference changes the arithmetic, not the policy: the same noise gives nearly the same chunk."""
    policy, _ = make_policy(denoiser)
    policy.eval().set_noise_scheduler("ddim", 4)
    obs = obs_batch()
    want = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))["action_pred"]
    policy.set_precision("bf16")
    assert next(policy.denoiser.parameters()).dtype == torch.bfloat16
    got = policy.predict_action(obs, generator=torch.Generator().manual_seed(3))["action_pred"]
    assert got.dtype == torch.float32 and got.shape == want.shape
    assert torch.allclose(got[..., :3], want[..., :3], atol=0.02)  # positions (m)
    pwm_error = (got[..., 6] - want[..., 6]).abs()  # gripper PWM, in 200..1000
    assert pwm_error.mean() < 8.0 and pwm_error.max() < 25.0
    with pytest.raises(ValueError, match="bf16 already"):
        policy.set_precision("fp32")
    with pytest.raises(ValueError, match="precision='fp16'"):
        policy.set_precision("fp16")


def test_bad_arguments_are_clear_errors():
    policy, _ = make_policy()
    with pytest.raises(ValueError, match="kind='euler'"):
        policy.set_noise_scheduler("euler", 10)
    with pytest.raises(ValueError, match="num_inference_steps=0"):
        policy.set_noise_scheduler("ddim", 0)
    obs = obs_batch()
    obs["state"] = obs["state"][:, :1]
    with pytest.raises(ValueError, match="n_obs_steps=2"):
        policy.predict_action(obs)
    with pytest.raises(ValueError, match="exceeds horizon=8"):
        make_policy(extra=["n_action_steps=8"])


def test_rotation_6d_components_can_pass_unstretched():
    stretched, _ = make_policy("unet")
    kept, _ = make_policy("unet", ["policy.rotation_normalization=identity"])
    for key in ("action", "state"):
        a, b = stretched.normalizer[key], kept.normalizer[key]
        assert torch.equal(b.scale[3:9], torch.ones(6)) and torch.equal(b.offset[3:9], torch.zeros(6))
        assert not torch.allclose(a.scale[3:9], torch.ones(6))  # limits stretch the narrow rotation ranges
        assert torch.equal(a.scale[:3], b.scale[:3]) and torch.equal(a.scale[9:], b.scale[9:])
    with pytest.raises(ValueError, match="rotation_normalization='minmax'"):
        make_policy("unet", ["policy.rotation_normalization=minmax"])


def test_rotation_6d_can_be_turned_off():
    policy, _ = make_policy("unet", ["policy.rotation_6d=false"])
    assert policy.learning_action_dim == 7 and policy.encoder.low_dim == 7
    out = policy.eval().predict_action(obs_batch())
    assert out["action"].shape == (B, N_ACT, 7)


def test_normalizer_in_state_dict_and_load_policy(tmp_path):
    policy, cfg = make_policy("transformer")
    assert any(k.startswith("normalizer.") for k in policy.state_dict())
    ema, _ = make_policy("transformer")
    with torch.no_grad():
        for p in ema.parameters():
            p.add_(0.01)
    cfg_dict = OmegaConf.to_container(cfg, resolve=True)
    cfg_dict["policy"]["encoder"]["pretrained_path"] = "/nonexistent/imagenet.pth"  # moved machines
    path = tmp_path / "epoch=0001.ckpt"
    save_checkpoint(path, {"cfg": cfg_dict, "model": policy.state_dict(), "ema_model": ema.state_dict()})
    write_policy_file(policy_file_path(path), ema, cfg_dict, weights="ema_model")
    loaded, loaded_cfg = load_policy(str(path))
    assert not loaded.training and loaded_cfg.horizon == HORIZON
    raw, _ = load_policy(str(path), use_ema=False)
    obs = obs_batch(3)
    for reference, rebuilt in [(ema.eval(), loaded), (policy.eval(), raw)]:
        a = reference.predict_action(obs, generator=torch.Generator().manual_seed(7))["action_pred"]
        b = rebuilt.predict_action(obs, generator=torch.Generator().manual_seed(7))["action_pred"]
        assert torch.allclose(a, b, atol=1e-5)
    assert not torch.allclose(loaded.denoiser.head.weight, raw.denoiser.head.weight)
