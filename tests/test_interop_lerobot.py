"""import-lerobot / export-lerobot: LeRobotDataset v3.0 written by pyarrow + PyAV, read back the same way."""
from __future__ import annotations

import json

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from diffusion_framework.data.__main__ import main
from diffusion_framework.data.replay_buffer import ReplayBuffer
from helpers_data import episode_meta
from helpers_interop import (aggregate_stats, decode_video, episode_stats, leftovers, mean_abs_error, set_feature_names,
                             smooth_frames, write_lerobot_v3)

LENGTHS = (10, 7, 12)
# Mean absolute error of our frames, uint8 levels, on these saturated 32x32 gradients: AV1 yuv420p crf 30
# (the default, LeRobot's; measured 4.5-5.7, most of it the halved colour resolution: lossless H.264
# yuv420p gives 3.8) and H.264 yuv444p crf 10 (measured 1.2-1.7).
VIDEO_MAE = {"yuv420p": 7.0, "yuv444p": 2.0}
QUANTILES = {"q01": 0.01, "q10": 0.10, "q50": 0.50, "q90": 0.90, "q99": 0.99}
# LeRobot's end-effector names (robot_kinematic_processor: ee.x .. ee.wz, a rotation vector) and an arm's joints.
EE_NAMES = ["ee.x", "ee.y", "ee.z", "ee.wx", "ee.wy", "ee.wz", "ee.gripper_pos"]
JOINT_NAMES = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "wrist_yaw", "gripper"]


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def lerobot_dir(tmp_path, rng):
    episodes = [{"state": rng.normal(size=(n, 7)).astype(np.float32), "action": rng.normal(size=(n, 7)).astype(np.float32),
                 "front": smooth_frames(rng, n), "wrist": smooth_frames(rng, n), "task": ["pick", "place", "pick"][i]}
                for i, n in enumerate(LENGTHS)]
    root = write_lerobot_v3(tmp_path / "so100", episodes, tasks=["pick", "place"])
    return set_feature_names(root, observation__state=EE_NAMES, action={"axes": EE_NAMES}), episodes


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
        assert mean_abs_error(frames, our_buffer._read_all(camera)) < VIDEO_MAE["yuv420p"]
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
    assert "robot_eef_pose <- observation.state[0:6], robot_gripper_pwm <- observation.state[6:7], " \
           "action <- action[0:7]" in out                                  # by the names our export writes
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
    assert max(errors) < VIDEO_MAE["yuv420p"], errors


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
    info["features"]["observation.state"]["names"] = EE_NAMES   # 7 names for 14 columns: not the columns' names
    (src / "meta/info.json").write_text(json.dumps(info))
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 2 and "observation.state has names ['ee.x', " in err and "not one per column of its shape [14]" in err
    assert "--map robot_eef_pose=observation.state[0:6] --map robot_gripper_pwm=observation.state[6:7]" in err
    assert "our robot_eef_pose, robot_gripper_pwm (" in err and "action is named" not in err   # action's are ours
    set_feature_names(src, observation__state=None)             # without names, only 7 columns are read as ours
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 2 and "observation.state has no names and shape [14]" in err, err
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr", "--map", "robot_eef_pose=action[1:7]",
                       "--map", "robot_gripper_pwm=observation.state[0:1]", "--map", "camera_1=")
    assert code == 0, err
    got = ReplayBuffer.open(tmp_path / "out.zarr").get_episode(0)
    np.testing.assert_array_equal(got["robot_eef_pose"], episodes[0]["action"][:, 1:])
    np.testing.assert_array_equal(got["robot_gripper_pwm"], episodes[0]["state"][:, :1])
    assert "camera_1" not in got


@pytest.mark.parametrize("state_names, action_names, pose, gripper, action_columns", [
    (EE_NAMES, {"axes": EE_NAMES}, slice(0, 6), slice(6, 7), [0, 1, 2, 3, 4, 5, 6]),  # LeRobot's ee.* spelling
    ({"motors": ["gripper.pos", "x", "y", "z", "rx", "ry", "rz"]},                     # ours, the gripper first
     {"ee.gripper_pos": 0, **{n: i + 1 for i, n in enumerate(EE_NAMES[:6])}},           # name -> column
     slice(1, 7), slice(0, 1), [1, 2, 3, 4, 5, 6, 0]),
    (None, None, slice(0, 6), slice(6, 7), [0, 1, 2, 3, 4, 5, 6]),                     # no names: ours, reported
])
def test_import_lerobot_takes_state_and_action_columns_by_their_names(lerobot_dir, tmp_path, capsys, state_names,
                                                                      action_names, pose, gripper, action_columns):
    src, episodes = lerobot_dir
    set_feature_names(src, observation__state=state_names, action=action_names)
    code, out, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 0, err
    got = ReplayBuffer.open(tmp_path / "out.zarr").get_episode(2)
    np.testing.assert_array_equal(got["robot_eef_pose"], episodes[2]["state"][:, pose])
    np.testing.assert_array_equal(got["robot_gripper_pwm"], episodes[2]["state"][:, gripper])
    np.testing.assert_array_equal(got["action"], episodes[2]["action"][:, action_columns])
    assert f"robot_eef_pose <- observation.state[{pose.start}:{pose.stop}]" in out
    assert ("observation.state has no names: read as ours, x y z rx ry rz gripper_pwm" in out) == (state_names is None)
    assert ("action has no names" in out) == (action_names is None)


@pytest.mark.parametrize("names", [JOINT_NAMES, ["x", "y", "z", "roll", "pitch", "yaw", "gripper"]])  # joints, Euler
def test_import_lerobot_refuses_names_that_are_not_ours_naming_them_until_mapped(lerobot_dir, tmp_path, capsys, names):
    src, episodes = lerobot_dir
    set_feature_names(src, observation__state=names, action={"motors": names})
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 2 and err.count("\n") == 1 and "so100/meta/info.json" in err, err
    assert f"observation.state is named {names!r}; action is named {names!r}" in err
    assert "our robot_eef_pose, action (" in err                            # the gripper column is named
    assert "--map robot_eef_pose=observation.state[0:6] --map action=action[0:7]" in err
    assert leftovers(tmp_path, "out.zarr") == []
    code, out, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr",
                         "--map", "robot_eef_pose=observation.state[0:6]", "--map", "action=action")
    assert code == 0, err
    got = ReplayBuffer.open(tmp_path / "out.zarr").get_episode(1)
    np.testing.assert_array_equal(got["robot_eef_pose"], episodes[1]["state"][:, :6])
    np.testing.assert_array_equal(got["robot_gripper_pwm"], episodes[1]["state"][:, 6:])   # "gripper", by name
    np.testing.assert_array_equal(got["action"], episodes[1]["action"])


def test_export_lerobot_stats_have_lerobots_quantiles_per_episode_and_overall(our_buffer, tmp_path, capsys):
    out = tmp_path / "lerobot"
    assert run(capsys, "export-lerobot", our_buffer.path, out)[0] == 0
    stats = json.loads((out / "meta/stats.json").read_text())
    data = pq.read_table(out / "data/chunk-000/file-000.parquet").to_pydict()
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pydict()
    ends = np.cumsum(LENGTHS)
    columns = {k: np.asarray(v, np.float64).reshape(29, -1) for k, v in data.items()}
    for camera in ("camera_0", "camera_1"):   # per channel, of the frames scaled to [0, 1], as LeRobot's
        columns[f"observation.images.{camera}"] = our_buffer._read_all(camera).reshape(29, -1, 3) / 255.0
    assert set(stats) == set(columns)
    for feature, values in columns.items():
        image = feature.startswith("observation.images.")
        per_episode = episode_stats(episodes, feature)
        for rows, got in [(values, stats[feature]), *zip(np.split(values, ends[:-1]), per_episode)]:
            flat = rows.reshape(-1, 3) if image else rows     # all pixels of each channel
            assert set(got) == {"min", "max", "mean", "std", "count", *QUANTILES}, feature
            assert got["count"] == [len(rows)], feature      # frames, also for images
            expected = {"min": flat.min(0), "max": flat.max(0), "mean": flat.mean(0), "std": flat.std(0),
                        **{k: np.quantile(flat, q, axis=0) for k, q in QUANTILES.items()}}
            for stat, value in expected.items():
                shape = (3, 1, 1) if image else value.shape
                np.testing.assert_allclose(got[stat], value.reshape(shape), rtol=1e-9, atol=1e-12, err_msg=f"{feature} {stat}")
        merged = aggregate_stats(per_episode)                # what LeRobot's edit and merge tools rebuild
        assert set(merged) == set(stats[feature])            # (its quantiles an envelope of the episodes')
        for stat in ("min", "max", "mean", "std", "count"):   # (pooling 1.7e9 s timestamps costs ~1e-8 of their std)
            np.testing.assert_allclose(merged[stat], stats[feature][stat], rtol=1e-6, atol=1e-12, err_msg=f"{feature} {stat}")


def test_export_lerobot_videos_default_to_lerobots_av1_yuv420p_and_keep_yuv444p_as_an_option(our_buffer, tmp_path,
                                                                                              capsys):
    for pix_fmt, argv, codec in [("yuv420p", [], "av1"), ("yuv444p", ["--pix-fmt", "yuv444p"], "h264")]:
        out = tmp_path / pix_fmt
        assert run(capsys, "export-lerobot", our_buffer.path, out, *argv)[0] == 0
        video = out / "videos/observation.images.camera_0/chunk-000/file-000.mp4"
        with av.open(str(video)) as container:
            stream = container.streams.video[0]
            assert (stream.codec.canonical_name, stream.codec_context.pix_fmt) == (codec, pix_fmt)
        info = json.loads((out / "meta/info.json").read_text())["features"]["observation.images.camera_0"]["info"]
        assert (info["video.codec"], info["video.pix_fmt"], info["video.g"]) == (codec, pix_fmt, 2)
        assert mean_abs_error(decode_video(video), our_buffer._read_all("camera_0")) < VIDEO_MAE[pix_fmt]
    code, _, err = run(capsys, "export-lerobot", our_buffer.path, tmp_path / "no", "--vcodec", "av1", "--pix-fmt", "yuv444p")
    assert code == 2 and "av1 video (libsvtav1) encodes yuv420p, not 'yuv444p'; use --vcodec h264" in err, err
    assert leftovers(tmp_path, "no") == []
