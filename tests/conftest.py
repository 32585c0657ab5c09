"""Test-wide settings: headless MuJoCo, one torch thread, wandb offline, fixed seeds, torch.compile's cache
in a temporary folder (not the user's ~/.cache/diffusion_framework/inductor)."""
import os
import tempfile

os.environ.setdefault("MUJOCO_GL", "osmesa")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("HYDRA_FULL_ERROR", "1")
os.environ.setdefault("TORCHINDUCTOR_CACHE_DIR", tempfile.mkdtemp(prefix="diffusion_framework_test_inductor_"))

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from diffusion_framework.configs import register_configs  # noqa: E402

torch.set_num_threads(1)
register_configs()  # the schemas conf/ builds on, for every compose() in the tests

REPO_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


@pytest.fixture
def repo_root() -> str:
    return REPO_ROOT



@pytest.fixture
def stops(monkeypatch) -> list:
    """How often the simulated arm was told to stop (the real stop runs): one entry per call."""
    from diffusion_framework.env.robots.sim_robot import SimRobot

    calls = []
    real = SimRobot.stop

    def stop(self):
        calls.append(1)
        return real(self)
    monkeypatch.setattr(SimRobot, "stop", stop)
    return calls
