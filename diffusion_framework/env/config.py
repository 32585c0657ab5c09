"""The env's typed configs: what every env shares (`EnvSettings`) and the two backends' schemas.

conf/env/*.yaml start from these (registered by `diffusion_framework.configs`), so a default is written
only here and a misspelt key is an error when the config is composed.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from omegaconf import MISSING

from diffusion_framework.env.homing import HomeConfig
from diffusion_framework.env.safety import SafetyLimits


@dataclass
class LatencyConfig:
    """Known delays (s). `robot_action_s`: the arm reaches a command this much late, so actions are
    commanded this much early (the simulated arm lags by it). `robot_obs_s`: robot states arrive this
    much late and are stamped that much earlier. Measure them: python -m diffusion_framework.env.calibrate."""

    robot_action_s: float = 0.0
    robot_obs_s: float = 0.0

    def __post_init__(self):
        if not (self.robot_action_s >= 0 and self.robot_obs_s >= 0):
            raise ValueError(f"env.latency: delays must be >= 0 s, got {self.robot_action_s}, {self.robot_obs_s}")


@dataclass
class EnvSettings:
    """`control_hz`: control ticks per second (actions, recording). `action_horizon_s`: actions stamped
    further ahead than this are dropped. `seed`: per-episode seeds derive from it."""

    control_hz: float = 10.0
    action_horizon_s: float = 2.0
    seed: int = 0
    latency: LatencyConfig = field(default_factory=LatencyConfig)
    safety: SafetyLimits = field(default_factory=SafetyLimits)
    home: HomeConfig = field(default_factory=HomeConfig)

    def __post_init__(self):
        if not (self.control_hz > 0 and self.action_horizon_s > 0):
            raise ValueError(f"env: need control_hz > 0 and action_horizon_s > 0, got {self.control_hz}, "
                             f"{self.action_horizon_s}")


@dataclass
class SimEnvConfig(EnvSettings):
    """env=sim: the MuJoCo arm (`robot`: a `SimArmConfig`) and its cameras (`cameras`: a `SimCameraRig`);
    `render: false` builds the scene state-only, without cameras."""

    _target_: str = "diffusion_framework.env.factory.build_sim_env"
    robot: Any = MISSING
    cameras: Any = MISSING
    render: bool = True


@dataclass
class RealEnvConfig(EnvSettings):
    """env=real: `robot` names a Robot adapter (`_target_` + its arguments), `cameras` a camera rig."""

    _target_: str = "diffusion_framework.env.factory.build_real_env"
    robot: Any = MISSING
    cameras: Any = MISSING
