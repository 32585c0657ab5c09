"""Latency calibration on the simulation with latencies injected into its arm and cameras."""
import os

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from diffusion_framework.common.paths import CONF_DIR, LAB_ENV
from diffusion_framework.env import make_env
from diffusion_framework.env.cameras.rigs import RealSenseCameraRig
from diffusion_framework.env.calibrate import measure_latency, measured_latency_file
from diffusion_framework.env.calibrate.__main__ import main
from helpers_env import compose_collect


def _measure(robot_s: float, camera_0_s: float, camera_1_s: float):
    cfg = compose_collect(["operator=t", "task.image_size=[32,32]", f"env.latency.robot_action_s={robot_s}",
                           f"env.cameras.latency_s={{camera_0:{camera_0_s},camera_1:{camera_1_s}}}"])
    with make_env(cfg.env, cfg.task) as env:
        env.reset(case=0, seed=0)
        return measure_latency(env)


def test_calibration_recovers_injected_latencies_within_10ms():
    own = _measure(0.0, 0.0, 0.0)  # the simulated arm's own response to a command (it tracks a target)
    assert 0.0 <= own.robot_action_s < 0.04
    assert all(abs(v) < 0.01 for v in own.camera_s.values())
    injected = _measure(0.08, 0.05, 0.12)
    assert injected.robot_action_s - own.robot_action_s == pytest.approx(0.08, abs=0.01)
    assert injected.camera_s["camera_0"] == pytest.approx(0.05, abs=0.01)
    assert injected.camera_s["camera_1"] == pytest.approx(0.12, abs=0.01)
    assert len(injected.per_move) == 4


def test_the_written_figures_are_what_env_real_then_uses_from_the_lab_directory(tmp_path, capsys, monkeypatch):
    lab = tmp_path / "lab"
    monkeypatch.setenv(LAB_ENV, str(lab))
    out = measured_latency_file()
    assert out == str(lab / "env" / "latency" / "measured.yaml")  # where hardware's measurement goes
    estimate = main(["task.image_size=[32,32]", "env.latency.robot_action_s=0.05",
                     "env.cameras.latency_s={camera_0:0.03,camera_1:0.07}", f"out={out}"])
    assert "robot command latency" in capsys.readouterr().out
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(config_name="collect", overrides=["operator=t", "env=real"])
    assert cfg.env.latency.robot_action_s == pytest.approx(estimate.robot_action_s, abs=1e-4)
    assert cfg.env.cameras.latency_s.camera_1 == pytest.approx(0.07, abs=0.01)
    assert OmegaConf.get_type(cfg.env.cameras) is RealSenseCameraRig  # the rest of env=real stays as it was
    monkeypatch.setenv(LAB_ENV, str(tmp_path / "another_lab"))
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):  # no file: real.yaml's own figures
        assert compose(config_name="collect", overrides=["operator=t", "env=real"]).env.latency.robot_action_s == 0.1
    assert not os.path.exists(os.path.join(CONF_DIR, "env", "latency"))  # the tracked conf/ is never written
