"""`python -m diffusion_framework.data view` (rerun) and `video` (mp4): an episode to look at."""
from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter

import av
import numpy as np
import pytest

from diffusion_framework.data.__main__ import main
from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.env.action_queue import ActionCounts
from diffusion_framework.env.env import Submitted
from diffusion_framework.eval.recording import TrialRecorder
from helpers_data import episode_meta, make_episode
from helpers_eval import eval_overrides, shared_tiny_run

LENGTH = 12


@pytest.fixture
def eval_dir(tmp_path, rng):
    """An eval dir as evaluation leaves it: rollouts.zarr (episode 1 a trial with its action log)."""
    with ReplayBuffer.create(tmp_path / "rollouts.zarr") as rb:
        rb.add_episode(make_episode(rng, 5), episode_meta(success=False))
        rb.add_episode(make_episode(rng, LENGTH), episode_meta(success=True))
    trial = TrialRecorder(str(tmp_path / "trials" / "epoch=0001" / "case_00" / "trial_00" / "attempt_1"))
    for k in range(3):  # three chunks of 4 actions, due one step apart from row 4k on
        due = 0.1 * (4 * k + np.arange(4))
        trial.add_step(due[0] - 0.1, due, np.full((4, 7), float(k)), Submitted(np.arange(4), ActionCounts()))
    trial.write({"episode": 1}, {}, fps=10.0)
    return tmp_path


def rrd_rows(path) -> Counter:
    """Rows per entity path of an .rrd file, read back with rerun's own reader."""
    import rerun as rr

    rows = Counter()
    for chunk in rr.chunk.RrdReader(path).stream().to_chunks():
        rows[chunk.entity_path] += chunk.num_rows
    return rows


def test_view_saves_an_rrd_with_cameras_state_action_and_predicted_chunks(eval_dir, tmp_path, capsys):
    out = tmp_path / "ep.rrd"
    assert main(["view", str(eval_dir / "rollouts.zarr"), "--episode", "-1", "--save", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    rows = rrd_rows(out)
    for entity in ["/camera/camera_0", "/camera/camera_1", "/state/x", "/state/rz", "/state/gripper_pwm",
                   "/action/x/executed", "/action/gripper_pwm/executed"]:
        assert rows[entity] == LENGTH, entity
    assert rows["/meta"] == 1
    chunks = {e for e in rows if e.startswith("/action/x/chunk_")}
    assert chunks == {f"/action/x/chunk_{k:04d}" for k in range(3)}
    assert all(rows[e] == 4 for e in chunks)


def test_view_chunk_values_and_steps_read_back(eval_dir, tmp_path):
    import rerun as rr

    out = tmp_path / "ep.rrd"
    assert main(["view", str(eval_dir / "rollouts.zarr"), "--episode", "1", "--save", str(out)]) == 0
    [chunk] = [c for c in rr.chunk.RrdReader(out).stream().to_chunks() if c.entity_path == "/action/y/chunk_0002"]
    batch = chunk.to_record_batch().to_pydict()
    assert batch["step"] == [8, 9, 10, 11]  # due at the rows' timestamps 0.8 .. 1.1 s
    assert [v[0] for v in batch["Scalars:scalars"]] == [2.0] * 4


def test_view_of_a_demonstration_has_no_chunks(eval_dir, tmp_path, rng):
    out = tmp_path / "demo.rrd"
    assert main(["view", str(eval_dir / "rollouts.zarr"), "--episode", "0", "--save", str(out)]) == 0
    rows = rrd_rows(out)
    assert rows["/camera/camera_0"] == 5 and not any("chunk_" in e for e in rows)


def test_view_without_rerun_names_the_extra(eval_dir, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun -> ImportError
    assert main(["view", str(eval_dir / "rollouts.zarr"), "--episode", "0"]) == 2
    assert capsys.readouterr().err.strip() == "error: `view` needs rerun: pip install -e '.[viewer]'"


def decoded(path) -> list[np.ndarray]:
    with av.open(str(path)) as video:
        return [f.to_ndarray(format="rgb24") for f in video.decode(video=0)]


def test_video_shows_both_cameras_scaled_up_with_a_caption(eval_dir, tmp_path, repo_root):
    out = tmp_path / "views" / "ep1.mp4"
    result = subprocess.run([sys.executable, "-m", "diffusion_framework.data", "video",
                             str(eval_dir / "rollouts.zarr"), "--episode", "1", str(out)],
                            capture_output=True, text=True, cwd=repo_root, timeout=120)
    assert result.returncode == 0, result.stderr
    assert f"wrote {out} ({LENGTH} frames)" in result.stdout
    frames = decoded(out)
    # 12x16 cameras x22 (the smallest factor reaching 256 px) side by side, over a 28 px caption.
    assert len(frames) == LENGTH and frames[0].shape == (12 * 22 + 28, 2 * 16 * 22, 3)
    with ReplayBuffer.open(eval_dir / "rollouts.zarr") as rb:
        source = rb.get_episode(1, keys=["camera_0", "camera_1"])
    expected = np.concatenate([np.kron(source[c][3], np.ones((22, 22, 1), np.uint8)) for c in ("camera_0", "camera_1")],
                              axis=1)
    assert np.abs(frames[3][:264].astype(int) - expected).mean() < 8  # the cameras, as recorded (lossy codec)
    captions = [f[264:] for f in frames]
    assert all(c.max() > 150 for c in captions)              # white text on the black strip
    assert np.abs(captions[0].astype(int) - captions[5]).sum() > 0   # "step 0/11" != "step 5/11"


def test_video_errors_name_the_problem(eval_dir, tmp_path, capsys):
    assert main(["video", str(eval_dir / "rollouts.zarr"), "--episode", "7", str(tmp_path / "x.mp4")]) == 2
    assert "episode 7 out of range" in capsys.readouterr().err
    assert main(["video", str(eval_dir / "rollouts.zarr"), "--episode", "0", str(tmp_path / "x.avi")]) == 2
    assert "must end in .mp4" in capsys.readouterr().err
    assert main(["video", str(tmp_path / "missing.zarr"), "--episode", "0", str(tmp_path / "x.mp4")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not (tmp_path / "x.mp4").exists()


def test_a_real_evaluation_trial_views_with_its_chunks_and_as_video(tmp_path_factory, tmp_path):
    """One sim trial of a tiny trained policy: the .rrd has a line per chunk it predicted, the video a
    frame per executed step."""
    from diffusion_framework.configs import compose_config
    from diffusion_framework.eval.evaluate import evaluate

    run_dir = shared_tiny_run(tmp_path_factory)
    eval_dir = tmp_path / "eval"
    evaluate(compose_config("eval_real", eval_overrides(run_dir, str(eval_dir), cases="[0]", n_trials=1,
                                                        checkpoints="['checkpoints/epoch=0002.ckpt']")))
    [trial] = [json.load(open(p)) for p in eval_dir.glob("trials/**/trial.json")]
    out = tmp_path / "trial.rrd"
    assert main(["view", str(eval_dir / "rollouts.zarr"), "--episode", str(trial["episode"]), "--save", str(out)]) == 0
    rows = rrd_rows(out)
    chunks = [e for e in rows if e.startswith("/action/z/chunk_")]
    assert len(chunks) == trial["policy_steps"] > 0 and all(rows[e] == 4 for e in chunks)  # n_action_steps=4
    assert rows["/camera/camera_1"] == rows["/action/z/executed"] == trial["executed"]
    assert main(["video", str(eval_dir / "rollouts.zarr"), "--episode", str(trial["episode"]),
                 str(tmp_path / "trial.mp4")]) == 0
    assert len(decoded(tmp_path / "trial.mp4")) == trial["executed"]
