"""`python -m diffusion_framework.data inspect`: a readable summary and clean errors."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from diffusion_framework.data.__main__ import main
from diffusion_framework.data.replay_buffer import ReplayBuffer
from helpers_data import episode_meta, make_episode


@pytest.fixture
def buffer_path(tmp_path, rng):
    path = tmp_path / "demo.zarr"
    with ReplayBuffer.create(path) as rb:
        for i, (op, ok) in enumerate([("alice", True), ("bob", False), ("alice", True)]):
            rb.add_episode(make_episode(rng, 10 + 5 * i), episode_meta(operator=op, success=ok, case=i % 2))
    return path


def test_inspect_prints_a_readable_summary(buffer_path, repo_root):
    result = subprocess.run([sys.executable, "-m", "diffusion_framework.data", "inspect", str(buffer_path)],
                            capture_output=True, text=True, cwd=repo_root, timeout=60)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    assert f"Replay buffer {buffer_path}" in out
    assert "episodes   3" in out and "steps      45" in out
    assert "operators  alice (2), bob (1)" in out
    assert "success    66.7% (2/3)" in out
    assert "cases      0 (2), 1 (1)" in out
    assert "length     min 10  mean 15  max 20 steps" in out
    assert "duration   min 1.0  mean 1.5  max 2.0 s" in out    # 10 steps at 10 fps = 1 s
    camera = next(line for line in out.splitlines() if line.strip().startswith("camera_0"))
    assert "(45, 12, 16, 3)" in camera and "uint8" in camera and "(1, 12, 16, 3)" in camera and "lz4" in camera
    assert "on disk" in out and "KB" in out


def test_inspect_json_and_validate(buffer_path, capsys):
    assert main(["inspect", str(buffer_path), "--json", "--validate"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 3 and summary["valid"] is True
    assert summary["keys"]["action"]["shape"] == [45, 7]
    assert summary["success"] == {"count": 2, "of": 3}


def test_inspect_reports_errors_without_traceback(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["inspect", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and "not a replay buffer" in err
    assert main(["inspect", str(tmp_path / "missing.zarr")]) == 2
    assert "does not exist" in capsys.readouterr().err
