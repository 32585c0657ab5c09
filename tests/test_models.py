"""Encoders, denoisers, EMA and checkpoint files on small synthetic tensors."""
import os

import pytest
import torch
from torch import nn
from torchvision.models import resnet18

from diffusion_framework.common.checkpoint import copy_checkpoint, load_checkpoint, save_checkpoint
from diffusion_framework.data.obs import ObsSpecError
from diffusion_framework.model.ema import EMA
from diffusion_framework.model.encoders import Crop, ObsEncoder, SpatialSoftmax
from diffusion_framework.model.transformer import DecoderLayer, TransformerDenoiser
from diffusion_framework.model.unet1d import ConditionalUnet1D, WindowConv1d

SHAPE_META = {
    "obs": {
        "camera_0": {"type": "rgb"},
        "camera_1": {"type": "rgb"},
        "state": {"type": "low_dim", "keys": ["robot_eef_pose", "robot_gripper_pwm"], "shape": [10]},
    },
    "action": {"shape": [10]},
}


def obs_batch(b: int = 2, to: int = 2, size: int = 32) -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "camera_0": torch.rand(b, to, 3, size, size, generator=g),
        "camera_1": torch.rand(b, to, 3, size, size, generator=g),
        "state": torch.randn(b, to, 10, generator=g),
    }


@pytest.mark.parametrize("backbone,feat", [("resnet18", 512), ("resnet34", 512), ("fpn_resnet34", 512)])
def test_encoder_shapes_and_groupnorm(backbone, feat):
    enc = ObsEncoder(SHAPE_META, image_size=(32, 32), backbone=backbone)
    assert enc.out_dim == 2 * feat + 10
    assert not any(isinstance(m, nn.modules.batchnorm._BatchNorm) for m in enc.modules())
    assert any(isinstance(m, nn.GroupNorm) for m in enc.modules())
    out = enc.eval()(obs_batch())
    assert out.shape == (2, 2, enc.out_dim)
    assert torch.equal(out[..., -10:], obs_batch()["state"])  # state concatenated as is


def test_spatial_softmax_finds_the_bright_spot():
    pool = SpatialSoftmax(in_channels=1, num_keypoints=1)
    with torch.no_grad():
        pool.keypoints.weight.fill_(1.0)
        pool.keypoints.bias.zero_()
        pool.log_temperature.fill_(-3.0)  # sharp
    maps = torch.zeros(2, 1, 9, 9)
    maps[0, 0, 2, 6] = 1.0  # row 2, column 6
    maps[1, 0, 8, 0] = 1.0
    xy = pool(maps)
    assert xy.shape == (2, 2)
    assert torch.allclose(xy, torch.tensor([[0.5, -0.5], [-1.0, 1.0]]), atol=0.01)  # (x, y) in [-1, 1]


@pytest.mark.parametrize("backbone", ["resnet18", "fpn_resnet34"])
def test_keypoint_encoder_on_small_images_keeps_a_map_with_extent(backbone):
    enc = ObsEncoder(SHAPE_META, (32, 32), backbone=backbone, pool="spatial_softmax", num_keypoints=8,
                     stem_maxpool=False, stages=3)
    body = enc.backbones[0].body
    assert len(body.stages) == 3 and not any(isinstance(m, nn.MaxPool2d) for m in body.stem)
    assert body(torch.rand(1, 3, 32, 32))[-1].shape[-2:] == (4, 4)  # stride 8: 4x4, not 1x1 as at stride 32
    if backbone == "resnet18":
        assert enc.feature_dim == 16  # 8 keypoints x (x, y)
    out = enc(obs_batch())
    assert out.shape == (2, 2, enc.out_dim) and torch.isfinite(out).all()
    with pytest.raises(ValueError, match="encoder.pool='max'"):
        ObsEncoder(SHAPE_META, (32, 32), pool="max")
    with pytest.raises(ValueError, match="encoder.stages=5"):
        ObsEncoder(SHAPE_META, (32, 32), stages=5)


def test_shared_encoder_has_one_backbone():
    per_camera = ObsEncoder(SHAPE_META, (32, 32), backbone="resnet18")
    shared = ObsEncoder(SHAPE_META, (32, 32), backbone="resnet18", share_rgb_model=True)
    assert len(per_camera.backbones) == 2 and len(shared.backbones) == 1
    assert shared.out_dim == per_camera.out_dim
    assert shared(obs_batch()).shape == (2, 2, shared.out_dim)
    # all cameras go through the one backbone in one call; each keeps its own slot of the features
    obs = obs_batch()
    swapped = {**obs, "camera_0": obs["camera_1"], "camera_1": obs["camera_0"]}
    out, out_swapped, f = shared.eval()(obs), shared(swapped), shared.feature_dim
    assert torch.allclose(out[..., :f], out_swapped[..., f : 2 * f], atol=1e-5)
    assert torch.allclose(out[..., f : 2 * f], out_swapped[..., :f], atol=1e-5)
    assert not torch.allclose(out[..., :f], out[..., f : 2 * f])


def test_feature_projection():
    enc = ObsEncoder(SHAPE_META, (32, 32), backbone="fpn_resnet34", feature_dim=24)
    assert enc.out_dim == 2 * 24 + 10
    assert enc(obs_batch()).shape == (2, 2, 58)


def test_crop_random_in_training_centre_in_eval():
    x = torch.arange(8 * 3 * 10 * 10, dtype=torch.float32).reshape(8, 3, 10, 10)
    crop = Crop((6, 6))
    centre = crop.eval()(x)
    assert torch.equal(centre, x[..., 2:8, 2:8])
    torch.manual_seed(0)
    train = crop.train()(x)
    assert train.shape == (8, 3, 6, 6)
    # every crop is a window of its own image, and not all windows are the centre one
    for i in range(8):
        top, left = divmod(int((train[i, 0, 0, 0] - x[i, 0, 0, 0]).item()), 10)
        assert torch.equal(train[i], x[i, :, top : top + 6, left : left + 6])
    assert not torch.equal(train, centre)


def test_encoder_rejects_wrong_image_size_and_missing_key():
    enc = ObsEncoder(SHAPE_META, (32, 32), backbone="resnet18")
    bad = obs_batch(size=40)
    with pytest.raises(ValueError, match="camera_0"):
        enc(bad)
    obs = obs_batch()
    del obs["camera_1"]
    with pytest.raises(ObsSpecError, match=r"the encoder's observation lacks key\(s\) \['camera_1'\]"):
        enc(obs)


def test_pretrained_weights_from_local_file_only(tmp_path):
    missing = tmp_path / "nope.pth"
    with pytest.raises(FileNotFoundError, match="nope.pth"):
        ObsEncoder(SHAPE_META, (32, 32), backbone="resnet18", pretrained_path=str(missing))
    reference = resnet18(weights=None)  # stands in for an ImageNet file (same keys, BatchNorm)
    path = tmp_path / "resnet18.pth"
    torch.save(reference.state_dict(), path)
    enc = ObsEncoder(SHAPE_META, (32, 32), backbone="resnet18", pretrained_path=str(path))
    body = enc.backbones[0].body
    assert torch.equal(body.stem[0].weight, reference.conv1.weight)
    assert torch.equal(body.stages[3][1].conv2.weight, reference.layer4[1].conv2.weight)
    assert torch.equal(body.stem[1].weight, reference.bn1.weight)  # BN affine -> GN affine
    with pytest.raises(KeyError, match="not a matching ResNet"):
        ObsEncoder(SHAPE_META, (32, 32), backbone="resnet34", pretrained_path=str(path))


SMALL_DENOISERS = [
    lambda: ConditionalUnet1D(10, 20, horizon=8, n_obs_steps=2, down_dims=(16, 32), step_embed_dim=16),
    lambda: TransformerDenoiser(10, 20, horizon=8, n_obs_steps=2, n_layers=2, n_heads=2, width=32),
]


@pytest.mark.parametrize("make", SMALL_DENOISERS)
def test_denoiser_shapes_and_conditioning(make):
    torch.manual_seed(0)
    net = make().eval()
    x, cond = torch.randn(3, 8, 10), torch.randn(3, 2, 20)
    out = net(x, torch.tensor([0, 5, 99]), cond)
    assert out.shape == (3, 8, 10)
    assert torch.allclose(net(x, 5, cond)[1], out[1], atol=1e-5)  # scalar timestep broadcasts
    assert not torch.allclose(net(x, 50, cond), net(x, 5, cond))  # the step matters
    assert not torch.allclose(net(x, 5, cond + 1), net(x, 5, cond))  # the observation matters


@pytest.mark.parametrize("make", SMALL_DENOISERS)
def test_denoise_with_a_prepared_condition_equals_forward(make):
    """Sampling prepares the observations' part once per chunk; per step it must give forward's result."""
    torch.manual_seed(0)
    net = make().eval()
    x, cond = torch.randn(3, 8, 10), torch.randn(3, 2, 20)
    condition = net.prepare_condition(cond)
    for t in (torch.tensor(7), torch.tensor([0, 5, 99]), 42):
        assert torch.allclose(net.denoise(x, t, condition), net(x, t, cond), atol=1e-5)


@pytest.mark.parametrize("batch", [1, 4])  # 1: the window product (rows <= out channels); 4: conv1d's own path
@pytest.mark.parametrize("c_in,c_out,k,stride,pad,length", [(6, 8, 5, 1, 2, 8), (8, 8, 3, 2, 1, 8), (8, 16, 1, 1, 0, 4),
                                                            (4, 4, 3, 2, 1, 7)])
def test_window_conv1d_matches_conv1d_values_and_gradients(c_in, c_out, k, stride, pad, length, batch):
    torch.manual_seed(0)
    reference = nn.Conv1d(c_in, c_out, k, stride=stride, padding=pad)
    conv = WindowConv1d(c_in, c_out, k, stride=stride, padding=pad)
    conv.load_state_dict(reference.state_dict())
    x = torch.randn(batch, c_in, length, requires_grad=True)
    want, got = reference(x), conv(x)
    assert got.shape == want.shape and torch.allclose(got, want, atol=1e-5)
    g_want = torch.autograd.grad(want.square().sum(), [x, *reference.parameters()])
    g_got = torch.autograd.grad(got.square().sum(), [x, *conv.parameters()])
    assert all(torch.allclose(a, b, atol=1e-4) for a, b in zip(g_got, g_want))
    with pytest.raises(ValueError, match="groups=1"):
        WindowConv1d(4, 4, 3, groups=2)


@pytest.mark.parametrize("train", [False, True])
def test_decoder_layer_matches_the_library_layer(train):
    """DecoderLayer is nn.TransformerDecoderLayer's computation with the same parameters (dropout 0 in training)."""
    torch.manual_seed(0)
    reference = nn.TransformerDecoderLayer(16, 2, 64, 0.0, "gelu", batch_first=True, norm_first=True)
    layer = DecoderLayer(16, 2, 64, 0.0, "gelu", batch_first=True, norm_first=True)
    layer.load_state_dict(reference.state_dict())
    reference.train(train), layer.train(train)
    x, memory = torch.randn(3, 6, 16), torch.randn(3, 4, 16)
    blocked = torch.arange(6)[None, :] > torch.arange(6)[:, None]
    memory_blocked = torch.rand(6, 4) > 0.5
    memory_blocked[:, 0] = False  # every token sees at least one memory token
    want = reference(x, memory, tgt_mask=blocked, memory_mask=memory_blocked)
    assert torch.allclose(layer(x, memory, ~blocked, ~memory_blocked), want, atol=1e-5)


def test_unet_rejects_bad_horizon():
    with pytest.raises(ValueError, match="horizon=10"):
        ConditionalUnet1D(10, 20, horizon=10, n_obs_steps=2, down_dims=(16, 32, 64))


def test_transformer_is_causal():
    torch.manual_seed(0)
    net = TransformerDenoiser(4, 6, horizon=6, n_obs_steps=3, n_layers=2, n_heads=2, width=16).eval()
    x, cond = torch.randn(1, 6, 4), torch.randn(1, 3, 6)
    base = net(x, 3, cond)
    x2 = x.clone()
    x2[:, 4] += 1.0  # a later action token ...
    assert torch.allclose(net(x2, 3, cond)[:, :4], base[:, :4], atol=1e-6)  # ... leaves earlier ones alone
    cond2 = cond.clone()
    cond2[:, 2] += 1.0  # the last observation (step 2) ...
    out = net(x, 3, cond2)
    assert torch.allclose(out[:, :2], base[:, :2], atol=1e-6)  # ... is invisible to actions 0 and 1
    assert not torch.allclose(out[:, 2:], base[:, 2:])


def test_ema_warmup_and_average():
    model = nn.Linear(2, 2)
    ema = EMA(model, power=0.75, max_value=0.9999)
    assert ema.decay(0) == 0.0 and ema.decay(1) == 0.0
    decays = [ema.decay(s) for s in range(2, 2000, 100)]
    assert all(a < b for a, b in zip(decays, decays[1:])) and decays[-1] < 0.9999
    assert ema.decay(10**9) == 0.9999
    with torch.no_grad():
        model.weight.fill_(1.0)
    ema.step(model)  # decay 0: copy
    assert torch.equal(ema.model.weight, model.weight)
    ema.optimization_step = 10**9
    with torch.no_grad():
        model.weight.fill_(2.0)
    ema.step(model)
    assert torch.allclose(ema.model.weight, torch.full((2, 2), 1.0001))
    assert not ema.model.weight.requires_grad


class Unpicklable:
    def __reduce__(self):
        raise RuntimeError("cannot pickle")


def test_checkpoint_atomic_and_clear_errors(tmp_path):
    path = tmp_path / "ckpts" / "latest.ckpt"
    save_checkpoint(path, {"cfg": {"a": 1}, "model": {"w": torch.ones(3)}})
    with pytest.raises(RuntimeError, match="cannot pickle"):
        save_checkpoint(path, {"cfg": {"a": 2}, "model": Unpicklable()})
    payload = load_checkpoint(path)
    assert payload["cfg"] == {"a": 1} and torch.equal(payload["model"]["w"], torch.ones(3))
    assert os.listdir(path.parent) == ["latest.ckpt"]  # no temp file left behind
    with pytest.raises(FileNotFoundError, match="missing.ckpt"):
        load_checkpoint(tmp_path / "missing.ckpt")
    with pytest.raises(KeyError, match="optimizer"):
        load_checkpoint(path, required=("cfg", "optimizer"))


def test_copy_checkpoint_survives_overwrite_of_source(tmp_path):
    src, dst = tmp_path / "epoch=0002.ckpt", tmp_path / "latest.ckpt"
    save_checkpoint(src, {"cfg": {}, "model": {"epoch": torch.tensor(2)}})
    copy_checkpoint(src, dst)
    save_checkpoint(src, {"cfg": {}, "model": {"epoch": torch.tensor(3)}})  # replaces the file, not its bytes
    assert int(load_checkpoint(dst)["model"]["epoch"]) == 2
    assert int(load_checkpoint(src)["model"]["epoch"]) == 3
    assert sorted(os.listdir(tmp_path)) == ["epoch=0002.ckpt", "latest.ckpt"]
