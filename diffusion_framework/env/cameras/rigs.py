"""Camera rigs: an env's two cameras (`camera_0` global, `camera_1` wrist) as one typed config each.

`camera=<rig>` picks one (conf/camera/*.yaml); `setup` names the placement and is stored with every
episode. A rig is opened by its env: the simulation's cameras render the shared Simulation, a real
rig's cameras stamp frames with the env's clock.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional

from diffusion_framework.common.clock import Clock
from diffusion_framework.data.contract import CAMERA_KEYS
from diffusion_framework.env.cameras.base import Camera
from diffusion_framework.sim.scene import CameraPlacement


def _per_camera(value) -> dict:
    return {key: value for key in CAMERA_KEYS}


def _check_keys(rig: str, **mappings: dict) -> None:
    for name, mapping in mappings.items():
        if sorted(mapping) != sorted(CAMERA_KEYS):
            raise ValueError(f"camera rig {rig}: {name} must name exactly {list(CAMERA_KEYS)}, got {sorted(mapping)}")
    bad = {k: v for k, v in mappings.get("latency_s", {}).items() if not v >= 0}
    if bad:
        raise ValueError(f"camera rig {rig}: latency_s must be >= 0 s, got {bad}")


@dataclass
class SimCameraRig:
    """Offscreen MuJoCo cameras; `global_camera` places camera_0 (the wrist camera rides the arm);
    `latency_s`: simulated pipeline delay, frames arrive this much later."""

    setup: str = "default"
    global_camera: CameraPlacement = field(default_factory=CameraPlacement)
    latency_s: dict[str, float] = field(default_factory=lambda: _per_camera(0.0))

    def __post_init__(self):
        _check_keys("sim", latency_s=self.latency_s)

    def open(self, sim) -> dict[str, Camera]:
        from diffusion_framework.env.cameras.sim_camera import SimCamera  # noqa: PLC0415

        return {k: SimCamera(sim, k, self.latency_s[k]) for k in CAMERA_KEYS}


@dataclass
class OpenCVCameraRig:
    """Any two cameras OpenCV opens: V4L2 device indices, or video files for replays."""

    setup: str = "default"
    sources: dict[str, Any] = field(default_factory=lambda: {"camera_0": 0, "camera_1": 2})
    latency_s: dict[str, float] = field(default_factory=lambda: _per_camera(0.1))

    def __post_init__(self):
        _check_keys("opencv", sources=self.sources, latency_s=self.latency_s)

    def open(self, image_size, clock: Clock) -> dict[str, Camera]:
        from diffusion_framework.env.cameras.opencv_camera import OpenCVCamera  # noqa: PLC0415

        return {k: OpenCVCamera(self.sources[k], image_size, self.latency_s[k], clock) for k in CAMERA_KEYS}


@dataclass
class RealSenseCameraRig:
    """Two Intel RealSense cameras (pip install '.[realsense]'). A null serial means the only connected
    device; with two connected, set both or start refuses to guess. `latency_s` applies only to frames
    without global device time."""

    setup: str = "default"
    serials: dict[str, Optional[str]] = field(default_factory=lambda: _per_camera(None))
    latency_s: dict[str, float] = field(default_factory=lambda: _per_camera(0.1))

    def __post_init__(self):
        _check_keys("realsense", serials=self.serials, latency_s=self.latency_s)

    def open(self, image_size, clock: Clock) -> dict[str, Camera]:
        from diffusion_framework.env.cameras.realsense_camera import RealSenseCamera  # noqa: PLC0415

        return {k: RealSenseCamera(self.serials[k], image_size, latency_s=self.latency_s[k], clock=clock)
                for k in CAMERA_KEYS}
