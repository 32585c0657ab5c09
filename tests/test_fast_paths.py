"""The speed switches change how the same arithmetic runs, not what it computes: torch.compile'd
inference (eval_real.py policy.compile=true) gives the eager policy's actions, and a training step
with training.channels_last or training.compile gives the eager step's loss and weights. They are
measured by bench/inference.py --compile and bench/train_step.py --compare; here they are checked
for correctness on the CPU (the same code paths run on a GPU)."""
from __future__ import annotations

import pytest
import torch
import torch._inductor.config as inductor_config
from omegaconf import OmegaConf

from diffusion_framework.common.checkpoint import save_checkpoint
from diffusion_framework.common.manifest import policy_file_path
from diffusion_framework.eval.evaluate import load_for_eval
from diffusion_framework.policy.loading import load_policy, write_policy_file
from helpers_train import make_buffer, tiny_overrides, train_workspace
from test_policy import make_policy, obs_batch


def small_graph(denoiser: str = "unet") -> list[str]:
    """One ResNet stage shared by both cameras, and a UNet of one level: the same kinds of layers (conv, group
    norm, pooling, FiLM, the UNet's window convolutions) in graphs that compile in a fraction of the minutes of
    the full ones (measured: a compiled training step's first three steps 109 s with two UNet levels, 69 s with one)."""
    return ["encoder.stages=1", "encoder.share_rgb_model=true", *(["denoiser.down_dims=[16]"] if denoiser == "unet" else [])]


@pytest.fixture(autouse=True)
def two_threads():
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("denoiser", ["unet", "transformer"])
def test_compiled_inference_predicts_the_eager_actions(denoiser):
    policy, _ = make_policy(denoiser, small_graph(denoiser))
    policy.eval().set_noise_scheduler("ddim", 4)
    keys = list(policy.state_dict())
    eager = [policy.predict_action(obs_batch(seed), generator=torch.Generator().manual_seed(seed))["action_pred"]
             for seed in (0, 1)]
    policy.compile_for_inference()
    for seed, want in zip((0, 1), eager):  # the second call runs the compiled graphs with new inputs
        got = policy.predict_action(obs_batch(seed), generator=torch.Generator().manual_seed(seed))["action_pred"]
        assert torch.allclose(got[..., :6], want[..., :6], atol=1e-4), (got - want).abs().max()  # pose
        assert torch.allclose(got[..., 6], want[..., 6], atol=0.05)  # gripper PWM, 200..1000
    assert not torch.equal(eager[0], eager[1])
    assert list(policy.state_dict()) == keys  # a compiled policy saves and loads as before
    with pytest.raises(ValueError, match="set the precision before compiling"):
        policy.set_precision("bf16")


def test_eval_loads_a_compiled_policy_on_request(tmp_path):
    """eval_real.py's policy.compile=true: load_for_eval compiles after the precision is set."""
    policy, cfg = make_policy("transformer", small_graph("transformer"))
    ckpt = str(tmp_path / "epoch=0001.ckpt")
    cfg_dict = OmegaConf.to_container(cfg, resolve=True)
    save_checkpoint(ckpt, {"cfg": cfg_dict, "model": policy.state_dict(), "ema_model": policy.state_dict()})
    write_policy_file(policy_file_path(ckpt), policy, cfg_dict, weights="ema_model")
    pcfg = OmegaConf.create({"use_ema": False, "scheduler": "ddim", "num_inference_steps": 3, "precision": "fp32",
                             "compile": True, "device": "cpu"})
    policy, _ = load_for_eval(ckpt, pcfg)
    eager, _ = load_policy(ckpt, use_ema=False)
    eager.set_noise_scheduler("ddim", 3)
    assert policy.compiled and not eager.compiled
    got, want = (p.predict_action(obs_batch(), generator=torch.Generator().manual_seed(0))["action_pred"]
                 for p in (policy, eager))
    assert torch.allclose(got[..., :6], want[..., :6], atol=1e-4)


@pytest.fixture(scope="module")
def buffer(tmp_path_factory) -> str:
    return make_buffer(tmp_path_factory.mktemp("fast") / "a.zarr", n_episodes=4, seed=0)


def steps_of(buffer: str, tmp_path, name: str, *overrides: str, n_steps: int = 3):
    """The losses of `n_steps` training steps on the buffer's first batches, and what the steps changed
    in the weights."""
    ws = train_workspace([*tiny_overrides([buffer]), *small_graph(), *overrides], tmp_path / name)
    ws.setup()
    ws.model.train()
    before = {k: v.detach().float().clone() for k, v in ws.model.state_dict().items()}
    batches = iter(ws.train_loader)
    losses = [ws.train_step(next(batches)) for _ in range(n_steps)]
    return ws, losses, {k: v.detach().float() - before[k] for k, v in ws.model.state_dict().items()}


@pytest.mark.parametrize("switch", ["training.channels_last=true", "training.compile=true"])
def test_a_training_step_with_a_speed_switch_matches_the_eager_step(buffer, tmp_path, switch):
    _, want_losses, want = steps_of(buffer, tmp_path, "eager")
    # inductor draws its own random numbers unless told to use eager's: the same diffusion noise here
    with inductor_config.patch(fallback_random=True):
        ws, losses, got = steps_of(buffer, tmp_path, "switched", switch)
    assert losses == pytest.approx(want_losses, rel=1e-4)
    assert list(got) == list(want)
    # What the steps changed in the weights, as a whole: a weight whose gradient is float noise takes an
    # Adam step of about the learning rate of either sign, so single weights are not compared. Measured:
    # channels_last 0 (bit for bit), compile 4e-5 of the change at 2 threads and 4e-3 at 1 thread; a step
    # that computed something else would differ by the order of the change itself.
    difference = torch.cat([(got[k] - want[k]).flatten() for k in want]).norm()
    change = torch.cat([want[k].flatten() for k in want]).norm()
    assert difference < 1e-2 * change, (difference / change).item()
    if switch == "training.channels_last=true":
        conv = ws.model.encoder.state_dict()
        four_d = [v for v in conv.values() if v.ndim == 4]
        assert four_d and all(v.is_contiguous(memory_format=torch.channels_last) for v in four_d)
        ema = [v for v in ws.ema.model.state_dict().values() if v.ndim == 4]
        assert all(v.is_contiguous(memory_format=torch.channels_last) for v in ema)
    else:
        assert isinstance(ws.loss, torch._dynamo.eval_frame.OptimizedModule)
