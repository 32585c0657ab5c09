"""Perception module: camera images + low-dim state -> one embedding per observation step.

Backbones (`resnet18`, `resnet34`, `fpn_resnet34`) use GroupNorm instead of BatchNorm, because
batch statistics and an EMA copy of the weights do not mix. Images get a random crop while the
module is in training mode and a centre crop in evaluation mode.

A trunk's last map is pooled by averaging (`pool="avg"`) or into keypoints (`pool="spatial_softmax"`:
the expected image coordinates of learned feature maps, as robomimic's and LeRobot's encoders do),
which keeps where things are. Small images need less downsampling for the map to have any extent:
`stem_maxpool=False` halves the stride of the trunk, `stages=3` ends it one stage early.
"""
from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Optional

import torch
from torch import nn
from torchvision.models import resnet18, resnet34
from torchvision.ops import FeaturePyramidNetwork

from diffusion_framework.data.obs import check_obs_keys

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
BACKBONES = ("resnet18", "resnet34", "fpn_resnet34")
POOLS = ("avg", "spatial_softmax")


@dataclass
class ResNetEncoderConfig:
    """encoder=resnet18|resnet34 (conf/encoder/): an `ObsEncoder`'s arguments, less the `shape_meta` and
    `image_size` the policy adds (`_partial_`). One backbone per camera unless `share_rgb_model`;
    `crop_ratio`: random crop in training, centre crop in eval (96 -> 84); `feature_dim`: project each
    camera's features to this size (null: none); `pool`: avg | spatial_softmax (`num_keypoints` per
    camera); `stem_maxpool: false` halves the trunk's stride and `stages` (1-4) is how many ResNet
    stages it keeps (small images keep a map with extent). `pretrained_path`: a local torchvision
    ImageNet state dict (.pth), never downloaded."""

    _target_: str = "diffusion_framework.model.encoders.ObsEncoder"
    _partial_: bool = True
    backbone: str = "resnet18"
    pretrained_path: Optional[str] = None
    share_rgb_model: bool = False
    crop_ratio: float = 0.875
    imagenet_norm: bool = True
    feature_dim: Optional[int] = None
    pool: str = "avg"
    num_keypoints: int = 32
    stem_maxpool: bool = True
    stages: int = 4


@dataclass
class FPNEncoderConfig(ResNetEncoderConfig):
    """encoder=fpn_resnet34: a ResNet34 per camera whose C2-C5 maps feed a Feature Pyramid Network of
    `fpn_channels` channels; its levels are pooled and fused into one embedding."""

    backbone: str = "fpn_resnet34"
    fpn_channels: int = 128


def group_norm(num_channels: int) -> nn.GroupNorm:
    """GroupNorm with 16 channels per group (at least one group)."""
    return nn.GroupNorm(max(1, num_channels // 16), num_channels)


def load_imagenet_weights(model: nn.Module, path: str) -> None:
    """Load a torchvision ImageNet state dict from a local file into a GroupNorm ResNet.

    BatchNorm affine parameters initialise the GroupNorm ones; running statistics and the
    classifier head are dropped. Nothing is ever downloaded.
    """
    if not os.path.isfile(path):
        raise FileNotFoundError(
            f"encoder.pretrained_path={path!r} does not exist; expected a local torchvision "
            "ImageNet state dict (.pth), or set encoder.pretrained_path=null to train from scratch"
        )
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, Mapping) and "state_dict" in state:
        state = state["state_dict"]
    dropped = ("running_mean", "running_var", "num_batches_tracked")
    state = {k: v for k, v in state.items() if not k.endswith(dropped) and not k.startswith("fc.")}
    own = {k: v for k, v in model.state_dict().items() if not k.startswith("fc.")}
    missing = sorted(set(own) - set(state))
    unexpected = sorted(set(state) - set(own))
    if missing or unexpected:
        raise KeyError(
            f"{path}: not a matching ResNet state dict (missing {missing[:5]}, unexpected {unexpected[:5]})"
        )
    bad = [k for k in own if own[k].shape != state[k].shape]
    if bad:
        raise ValueError(f"{path}: shape mismatch for {bad[:5]}; wrong ResNet depth?")
    model.load_state_dict(state, strict=False)  # only the unused classifier head stays random


class ResNetBackbone(nn.Module):
    """ResNet18/34 trunk with GroupNorm; returns the feature maps of its stages (C2..C5)."""

    def __init__(self, depth: int, pretrained_path: str | None = None, stem_maxpool: bool = True, stages: int = 4):
        super().__init__()
        builders = {18: resnet18, 34: resnet34}
        if depth not in builders:
            raise ValueError(f"ResNet depth must be 18 or 34, got {depth}")
        if not 1 <= stages <= 4:
            raise ValueError(f"encoder.stages={stages}; expected 1..4 (ResNet stages kept)")
        net = builders[depth](weights=None, norm_layer=group_norm)
        if pretrained_path:
            load_imagenet_weights(net, pretrained_path)
        self.stem = nn.Sequential(net.conv1, net.bn1, net.relu, *([net.maxpool] if stem_maxpool else []))
        self.stages = nn.ModuleList([net.layer1, net.layer2, net.layer3, net.layer4][:stages])
        self.channels = [64, 128, 256, 512][:stages]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        x = self.stem(x)
        maps = []
        for stage in self.stages:
            x = stage(x)
            maps.append(x)
        return maps


class SpatialSoftmax(nn.Module):
    """(N, C, H, W) -> (N, 2K): a 1x1 conv makes K maps; each map's softmax over the image gives the
    expected (x, y) of its keypoint in [-1, 1]. The softmax temperature is learned."""

    def __init__(self, in_channels: int, num_keypoints: int = 32):
        super().__init__()
        self.keypoints = nn.Conv2d(in_channels, num_keypoints, kernel_size=1)
        self.log_temperature = nn.Parameter(torch.zeros(()))
        self.out_dim = 2 * num_keypoints

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        logits = self.keypoints(x).flatten(2) / self.log_temperature.exp()  # (N, K, H*W)
        weights = torch.softmax(logits, dim=-1)
        ys, xs = torch.meshgrid(torch.linspace(-1, 1, h, device=x.device, dtype=x.dtype),
                                torch.linspace(-1, 1, w, device=x.device, dtype=x.dtype), indexing="ij")
        grid = torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=-1)  # (H*W, 2)
        return (weights @ grid).flatten(1)


def make_pool(kind: str, channels: int, num_keypoints: int) -> nn.Module:
    """A feature map -> vector pooling: global average or spatial-softmax keypoints."""
    if kind == "avg":
        pool = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Flatten())
        pool.out_dim = channels
        return pool
    if kind == "spatial_softmax":
        return SpatialSoftmax(channels, num_keypoints)
    raise ValueError(f"encoder.pool={kind!r}; expected one of {POOLS}")


class ResNetEncoder(nn.Module):
    """ResNet trunk, its last map pooled (average or keypoints) -> (N, out_dim)."""

    def __init__(self, depth: int, pretrained_path: str | None = None, pool: str = "avg", num_keypoints: int = 32,
                 stem_maxpool: bool = True, stages: int = 4):
        super().__init__()
        self.body = ResNetBackbone(depth, pretrained_path, stem_maxpool, stages)
        self.pool = make_pool(pool, self.body.channels[-1], num_keypoints)
        self.out_dim = self.pool.out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(self.body(x)[-1])


class FPNResNetEncoder(nn.Module):
    """ResNet34 trunk whose C2..C5 feed a Feature Pyramid Network; each level is pooled (average, or
    keypoints, which keep the spatial layout of every level) and the pooled levels are fused."""

    def __init__(self, pretrained_path: str | None = None, fpn_channels: int = 128, out_dim: int = 512,
                 pool: str = "avg", num_keypoints: int = 32, stem_maxpool: bool = True, stages: int = 4):
        super().__init__()
        self.body = ResNetBackbone(34, pretrained_path, stem_maxpool, stages)
        self.fpn = FeaturePyramidNetwork(self.body.channels, fpn_channels, norm_layer=group_norm)
        self.pools = nn.ModuleList(make_pool(pool, fpn_channels, num_keypoints) for _ in self.body.channels)
        self.fuse = nn.Sequential(nn.Linear(sum(p.out_dim for p in self.pools), out_dim), nn.Mish())
        self.out_dim = out_dim

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        maps = self.body(x)
        levels = self.fpn({str(i): m for i, m in enumerate(maps)})
        pooled = [pool(level) for pool, level in zip(self.pools, levels.values())]
        return self.fuse(torch.cat(pooled, dim=-1))


def build_backbone(name: str, pretrained_path: str | None = None, fpn_channels: int = 128, **trunk) -> nn.Module:
    """Image encoder by name: one of BACKBONES; `trunk`: pool, num_keypoints, stem_maxpool, stages."""
    if name == "resnet18":
        return ResNetEncoder(18, pretrained_path, **trunk)
    if name == "resnet34":
        return ResNetEncoder(34, pretrained_path, **trunk)
    if name == "fpn_resnet34":
        return FPNResNetEncoder(pretrained_path, fpn_channels, **trunk)
    raise ValueError(f"encoder.backbone={name!r}; expected one of {BACKBONES}")


class Crop(nn.Module):
    """Random crop per image in training mode, centre crop in evaluation mode."""

    def __init__(self, crop_shape: tuple[int, int]):
        super().__init__()
        self.crop_shape = tuple(int(c) for c in crop_shape)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        ch, cw = self.crop_shape
        if (ch, cw) == (h, w):
            return x
        if not self.training:
            top, left = (h - ch) // 2, (w - cw) // 2
            return x[..., top : top + ch, left : left + cw]
        n = x.shape[0]
        top = torch.randint(0, h - ch + 1, (n,), device=x.device)
        left = torch.randint(0, w - cw + 1, (n,), device=x.device)
        rows = (top[:, None] + torch.arange(ch, device=x.device))[:, :, None]  # (N, ch, 1)
        cols = (left[:, None] + torch.arange(cw, device=x.device))[:, None, :]  # (N, 1, cw)
        batch = torch.arange(n, device=x.device)[:, None, None]
        return x.permute(0, 2, 3, 1)[batch, rows, cols].permute(0, 3, 1, 2)


class ObsEncoder(nn.Module):
    """All cameras (one backbone each, or one shared) + the low-dim state -> (B, To, out_dim)."""

    def __init__(
        self,
        shape_meta: Mapping,
        image_size: tuple[int, int],
        backbone: str = "resnet18",
        pretrained_path: str | None = None,
        share_rgb_model: bool = False,
        crop_ratio: float = 0.875,
        imagenet_norm: bool = True,
        fpn_channels: int = 128,
        feature_dim: int | None = None,
        pool: str = "avg",
        num_keypoints: int = 32,
        stem_maxpool: bool = True,
        stages: int = 4,
    ):
        super().__init__()
        obs_meta = shape_meta["obs"]
        self.rgb_keys = [k for k, m in obs_meta.items() if m["type"] == "rgb"]
        self.low_dim_keys = [k for k, m in obs_meta.items() if m["type"] == "low_dim"]
        unknown = [k for k, m in obs_meta.items() if m["type"] not in ("rgb", "low_dim")]
        if unknown:
            raise ValueError(f"shape_meta.obs: keys {unknown} have a type other than 'rgb'/'low_dim'")
        if not 0.0 < crop_ratio <= 1.0:
            raise ValueError(f"encoder.crop_ratio={crop_ratio}; expected 0 < ratio <= 1")
        self.image_size = tuple(int(s) for s in image_size)
        crop_shape = tuple(max(1, round(s * crop_ratio)) for s in self.image_size)
        self.crop = Crop(crop_shape)
        self.share_rgb_model = share_rgb_model
        n_models = 1 if share_rgb_model else len(self.rgb_keys)
        self.backbones = nn.ModuleList(
            build_backbone(backbone, pretrained_path, fpn_channels, pool=pool, num_keypoints=num_keypoints,
                           stem_maxpool=stem_maxpool, stages=stages)
            for _ in range(n_models)
        )
        width = self.backbones[0].out_dim
        # optional per-camera projection: fewer, learned image features next to the low-dim state
        self.projections = nn.ModuleList(
            nn.Linear(width, feature_dim) if feature_dim else nn.Identity() for _ in range(n_models)
        )
        self.feature_dim = feature_dim or width
        self.imagenet_norm = imagenet_norm
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.low_dim = sum(int(obs_meta[k]["shape"][0]) for k in self.low_dim_keys)
        self.out_dim = len(self.rgb_keys) * self.feature_dim + self.low_dim

    def _check(self, key: str, x: torch.Tensor) -> None:
        if x.ndim != 5 or x.shape[2] != 3 or tuple(x.shape[-2:]) != self.image_size:
            raise ValueError(
                f"obs[{key!r}] has shape {tuple(x.shape)}; expected (B, To, 3, {self.image_size[0]}, "
                f"{self.image_size[1]})"
            )

    def forward(self, obs: Mapping[str, torch.Tensor]) -> torch.Tensor:
        check_obs_keys(obs, self.rgb_keys + self.low_dim_keys, "the encoder's observation")
        b, to = obs[(self.rgb_keys + self.low_dim_keys)[0]].shape[:2]
        images = []
        for key in self.rgb_keys:
            self._check(key, obs[key])
            x = self.crop(obs[key].reshape(b * to, *obs[key].shape[2:]))
            images.append((x - self.mean) / self.std if self.imagenet_norm else x)
        if self.share_rgb_model:  # one backbone: all cameras in one batched call
            per_camera = self.projections[0](self.backbones[0](torch.cat(images))).chunk(len(images))
        else:
            per_camera = [proj(net(x)) for proj, net, x in zip(self.projections, self.backbones, images)]
        features = [f.reshape(b, to, -1) for f in per_camera]
        features.extend(obs[k].reshape(b, to, -1) for k in self.low_dim_keys)
        return torch.cat(features, dim=-1)
