"""import-lerobot / export-lerobot: LeRobotDataset v3.0 written by pyarrow + PyAV, read back the same way."""
from __future__ import annotations

import json

import numpy as np
import pyarrow.parquet as pq
import pytest

from diffusion_framework.data.__main__ import main
from diffusion_framework.data.replay_buffer import ReplayBuffer
from helpers_data import episode_meta
from helpers_interop import decode_video, leftovers, mean_abs_error, smooth_frames, write_lerobot_v3

LENGTHS = (10, 7, 12)
VIDEO_MAE = 2.0   # mean absolute error of our H.264 frames (crf 10, yuv444p), uint8 levels; measured ~1.2


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def lerobot_dir(tmp_path, rng):
    episodes = [{"state": rng.normal(size=(n, 7)).astype(np.float32), "action": rng.normal(size=(n, 7)).astype(np.float32),
                 "front": smooth_frames(rng, n), "wrist": smooth_frames(rng, n), "task": ["pick", "place", "pick"][i]}
                for i, n in enumerate(LENGTHS)]
    return write_lerobot_v3(tmp_path / "so100", episodes, tasks=["pick", "place"]), episodes


@pytest.fixture
def our_buffer(tmp_path, rng):
    path = tmp_path / "ours.zarr"
    with ReplayBuffer.create(path) as rb:
        for i, n in enumerate(LENGTHS):
            rb.add_episode({"camera_0": smooth_frames(rng, n), "camera_1": smooth_frames(rng, n),
                            "robot_eef_pose": rng.normal(size=(n, 6)).astype(np.float32),
                            "robot_gripper_pwm": rng.uniform(1000, 2000, (n, 1)).astype(np.float32),
                            "action": rng.normal(size=(n, 7)).astype(np.float32),
                            "timestamp": 1.7e9 + 60.0 * i + 0.1 * np.arange(n) + rng.uniform(0, 0.01, n)},
                           episode_meta(operator=["alice", "bob", "alice"][i], case=i, success=i != 1,
                                        task=["pour", "stack", "pour"][i], arranger="dan", notes={"k": i}))
    return ReplayBuffer.open(path)


def test_import_lerobot_dataset_written_by_pyarrow_and_pyav(lerobot_dir, tmp_path, capsys):
    src, episodes = lerobot_dir
    code, out, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr", "--meta", "operator=erin")
    assert code == 0, err
    rb = ReplayBuffer.open(tmp_path / "out.zarr")
    rb.validate()
    np.testing.assert_array_equal(rb.episode_ends, np.cumsum(LENGTHS))
    decoded = {c: decode_video(src / f"videos/observation.images.{c}/chunk-000/file-000.mp4") for c in ("front", "wrist")}
    for i, ep in enumerate(episodes):
        got, s = rb.get_episode(i), rb.episode_slice(i)
        np.testing.assert_array_equal(got["robot_eef_pose"], ep["state"][:, :6])
        np.testing.assert_array_equal(got["robot_gripper_pwm"], ep["state"][:, 6:])
        np.testing.assert_array_equal(got["action"], ep["action"])
        np.testing.assert_allclose(got["timestamp"], np.arange(len(ep["action"])) / 10, atol=1e-6)
        np.testing.assert_array_equal(got["camera_0"], decoded["front"][s])   # the frames the file holds, in place
        np.testing.assert_array_equal(got["camera_1"], decoded["wrist"][s])
        meta = rb.episode_meta(i)
        assert (meta["task"], meta["operator"], meta["fps"], meta["camera_setup"]) == (ep["task"], "erin", 10.0, "unknown")
    assert "camera_0 <- observation.images.front" in out and "camera_1 <- observation.images.wrist" in out
    assert "camera_setup='unknown'  (3 of 3 episodes)" in out and "operator=" not in out and "task=" not in out


def test_export_lerobot_layout_read_back_with_pyarrow_and_pyav(our_buffer, tmp_path, capsys):
    out = tmp_path / "lerobot"
    code, stdout, err = run(capsys, "export-lerobot", our_buffer.path, out)
    assert code == 0, err
    info = json.loads((out / "meta/info.json").read_text())
    assert (info["codebase_version"], info["fps"], info["total_episodes"], info["total_frames"]) == ("v3.0", 10.0, 3, 29)
    assert info["features"]["observation.images.camera_0"]["shape"] == [32, 32, 3]
    assert info["data_path"].format(chunk_index=0, file_index=0) == "data/chunk-000/file-000.parquet"
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pydict()
    assert tasks == {"task_index": [0, 1], "task": ["pour", "stack"]}
    assert episodes["length"] == list(LENGTHS) and episodes["operator"] == ["alice", "bob", "alice"]
    assert episodes["success"] == [True, False, True] and episodes["arranger"] == ["dan"] * 3
    assert episodes["tasks"] == [["pour"], ["stack"], ["pour"]] and json.loads(episodes["extra_meta"][1]) == {"notes": {"k": 1}}
    pose, gripper, action = (our_buffer._read_all(k) for k in ("robot_eef_pose", "robot_gripper_pwm", "action"))
    np.testing.assert_array_equal(np.array(data["observation.state"], np.float32), np.hstack([pose, gripper]))
    np.testing.assert_array_equal(np.array(data["action"], np.float32), action)
    np.testing.assert_array_equal(data["absolute_timestamp"], our_buffer._read_all("timestamp"))
    assert data["index"] == list(range(29)) and data["task_index"][:10] == [0] * 10
    np.testing.assert_allclose(data["timestamp"][:10], np.arange(10) / 10, atol=1e-6)
    for camera in ("camera_0", "camera_1"):
        key = f"observation.images.{camera}"
        frames = decode_video(out / f"videos/{key}/chunk-000/file-000.mp4")
        assert len(frames) == 29
        assert mean_abs_error(frames, our_buffer._read_all(camera)) < VIDEO_MAE
        assert episodes[f"videos/{key}/from_timestamp"] == [0.0, 1.0, 1.7]
        assert episodes[f"videos/{key}/to_timestamp"] == [1.0, 1.7, 2.9]
    stats = json.loads((out / "meta/stats.json").read_text())
    np.testing.assert_allclose(stats["action"]["mean"], action.mean(axis=0), rtol=1e-5)
    assert set(stats["observation.images.camera_0"]) >= {"min", "max", "mean", "std"}
    assert np.shape(stats["observation.images.camera_0"]["mean"]) == (3, 1, 1)
    assert leftovers(tmp_path, "lerobot") == ["lerobot"]


def test_round_trip_ours_lerobot_ours_is_exact_for_numbers(our_buffer, tmp_path, capsys):
    assert run(capsys, "export-lerobot", our_buffer.path, tmp_path / "lerobot")[0] == 0
    code, out, err = run(capsys, "import-lerobot", tmp_path / "lerobot", tmp_path / "back.zarr")
    assert code == 0, err
    assert "filled" not in out                                             # every field came back
    back = ReplayBuffer.open(tmp_path / "back.zarr")
    np.testing.assert_array_equal(back.episode_ends, our_buffer.episode_ends)
    errors = []
    for i in range(our_buffer.n_episodes):
        ours, got = our_buffer.get_episode(i), back.get_episode(i)
        for key in ("robot_eef_pose", "robot_gripper_pwm", "action", "timestamp"):
            assert got[key].dtype == ours[key].dtype
            np.testing.assert_array_equal(got[key], ours[key], err_msg=key)
        errors += [mean_abs_error(got[c], ours[c]) for c in ("camera_0", "camera_1")]
        meta = back.episode_meta(i)
        assert meta.pop("imported_from")["episode"] == i and meta == our_buffer.episode_meta(i)
    assert max(errors) < VIDEO_MAE, errors


def test_export_lerobot_checks_frame_sizes_first_and_refuses_to_overwrite(our_buffer, tmp_path, rng, capsys):
    odd = tmp_path / "odd.zarr"
    with ReplayBuffer.create(odd) as rb:
        ep = {k: v for k, v in our_buffer.get_episode(0).items() if k != "camera_1"}
        rb.add_episode({**ep, "camera_0": rng.integers(0, 256, (10, 33, 31, 3), np.uint8)}, our_buffer.episode_meta(0))
    code, _, err = run(capsys, "export-lerobot", odd, tmp_path / "lerobot", "--pix-fmt", "yuv420p")
    assert code == 2 and "odd.zarr camera_0: frames are 33x31" in err and "even height and width" in err
    assert leftovers(tmp_path, "lerobot") == []
    (tmp_path / "lerobot").mkdir()
    code, _, err = run(capsys, "export-lerobot", our_buffer.path, tmp_path / "lerobot")
    assert code == 2 and "already exists" in err and "--force" in err
    assert run(capsys, "export-lerobot", our_buffer.path, tmp_path / "lerobot", "--force")[0] == 0
    assert (tmp_path / "lerobot/meta/info.json").is_file() and leftovers(tmp_path, "lerobot") == ["lerobot"]


def test_import_lerobot_bad_input_is_one_clear_error_and_leaves_no_output(lerobot_dir, tmp_path, capsys):
    src, _ = lerobot_dir
    out = tmp_path / "out.zarr"
    (src / "videos/observation.images.wrist/chunk-000/file-000.mp4").unlink()
    code, _, err = run(capsys, "import-lerobot", src, out)
    assert code == 2 and "observation.images.wrist" in err and "video file missing" in err, err
    assert leftovers(tmp_path, "out.zarr") == []
    (src / "meta/info.json").unlink()
    code, _, err = run(capsys, "import-lerobot", src, out)
    assert code == 2 and err.count("\n") == 1 and "meta/info.json does not exist" in err, err
    assert leftovers(tmp_path, "out.zarr") == []
    code, _, err = run(capsys, "import-lerobot", tmp_path / "nowhere", out)
    assert code == 2 and "nowhere/meta/info.json" in err


def test_import_lerobot_with_a_foreign_state_needs_a_key_map(lerobot_dir, tmp_path, capsys):
    src, episodes = lerobot_dir
    info = json.loads((src / "meta/info.json").read_text())
    info["features"]["observation.state"]["shape"] = [14]
    (src / "meta/info.json").write_text(json.dumps(info))
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 2 and "observation.state has shape [14]" in err and "--map robot_eef_pose=" in err
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr", "--map", "robot_eef_pose=action[1:7]",
                       "--map", "robot_gripper_pwm=observation.state[0:1]", "--map", "camera_1=")
    assert code == 0, err
    got = ReplayBuffer.open(tmp_path / "out.zarr").get_episode(0)
    np.testing.assert_array_equal(got["robot_eef_pose"], episodes[0]["action"][:, 1:])
    np.testing.assert_array_equal(got["robot_gripper_pwm"], episodes[0]["state"][:, :1])
    assert "camera_1" not in got
