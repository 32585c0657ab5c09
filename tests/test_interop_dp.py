"""import-dp / export-dp: Diffusion Policy and UMI zarr v2 replay buffers in and out, clean errors."""
from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest
import zarr
from imagecodecs.numcodecs import Jpeg2k, Jpegxl
from zarr.storage import ZipStore

from diffusion_framework.data.replay_buffer import ReplayBuffer
from helpers_data import episode_meta
from helpers_interop import IMAGE_HW, assert_import_dp_refuses, leftovers, run, smooth_frames, write_zarr_v2_buffer

LENGTHS = (10, 7, 12)


def dp_episode(rng, n, t0):
    """Diffusion Policy real-robot keys and dtypes (float64 low-dim, 6-D action, absolute timestamps)."""
    return {
        "camera_0": smooth_frames(rng, n), "camera_1": smooth_frames(rng, n),
        "robot_eef_pose": rng.normal(size=(n, 6)), "robot_gripper_qpos": rng.uniform(0, 0.08, (n, 1)),
        "action": rng.normal(size=(n, 6)), "timestamp": t0 + 0.1 * np.arange(n) + rng.uniform(0, 0.01, n),
        "stage": np.zeros(n, np.int64),
    }


def umi_episode(rng, n):
    return {"camera0_rgb": smooth_frames(rng, n), "robot0_eef_pos": rng.normal(size=(n, 3)),
            "robot0_eef_rot_axis_angle": rng.normal(size=(n, 3)), "robot0_gripper_width": rng.uniform(0, 0.08, (n, 1))}


@pytest.fixture
def dp_zip(tmp_path, rng):
    episodes = [dp_episode(rng, n, 1.7e9 + 100 * i) for i, n in enumerate(LENGTHS)]
    jpeg = Jpeg2k(level=50)  # lossy, as Diffusion Policy stores its real-robot frames
    return write_zarr_v2_buffer(tmp_path / "dp.zarr.zip", episodes, {"camera_0": jpeg, "camera_1": jpeg}), episodes


def test_import_dp_maps_keys_converts_gripper_and_reports_defaults(dp_zip, tmp_path, capsys):
    src, episodes = dp_zip
    code, out, err = run(capsys, "import-dp", src, tmp_path / "out.zarr")
    assert code == 0, err
    rb = ReplayBuffer.open(tmp_path / "out.zarr")
    rb.validate()
    np.testing.assert_array_equal(rb.episode_ends, np.cumsum(LENGTHS))
    source = zarr.open_group(ZipStore(src, mode="r"), mode="r", zarr_format=2)   # the decoded (lossy) frames
    for i, ep in enumerate(episodes):
        got, s = rb.get_episode(i), rb.episode_slice(i)
        np.testing.assert_array_equal(got["camera_0"], source["data/camera_0"][s])
        np.testing.assert_array_equal(got["camera_1"], source["data/camera_1"][s])
        np.testing.assert_array_equal(got["robot_eef_pose"], ep["robot_eef_pose"].astype(np.float32))
        np.testing.assert_array_equal(got["robot_gripper_pwm"], ep["robot_gripper_qpos"].astype(np.float32))
        np.testing.assert_array_equal(got["action"], np.hstack([ep["action"], ep["robot_gripper_qpos"]]).astype(np.float32))
        np.testing.assert_array_equal(got["timestamp"], ep["timestamp"])
        meta = rb.episode_meta(i)
        assert meta["operator"] == meta["task"] == meta["camera_setup"] == "unknown"
        assert meta["start_time"] == ep["timestamp"][0] and 9 < meta["fps"] < 11   # from the timestamps
    assert sorted(rb.keys()) == ["action", "camera_0", "camera_1", "robot_eef_pose", "robot_gripper_pwm", "timestamp"]
    assert "operator='unknown'  (3 of 3 episodes)" in out and "task='unknown'" in out
    assert "robot_gripper_pwm = 1 * robot_gripper_qpos + 0" in out and "not imported" in out and "stage" in out
    assert "fps=" not in out and "start_time=" not in out                          # measured, not defaulted


def test_import_umi_directory_with_key_map_gripper_scale_and_fps(tmp_path, rng, capsys):
    episodes = [umi_episode(rng, n) for n in LENGTHS]
    src = write_zarr_v2_buffer(tmp_path / "umi.zarr", episodes, {"camera0_rgb": Jpegxl(lossless=True)}, zip_store=False)
    code, out, err = run(capsys, "import-dp", src, tmp_path / "out.zarr", "--fps", 20, "--gripper-scale", 1000,
                         "--gripper-offset", 5, "--map", "camera_0=camera0_rgb", "--map", "camera_1=",
                         "--meta", "operator=carol", "--meta", "case=3")
    assert code == 0, err
    rb = ReplayBuffer.open(tmp_path / "out.zarr")
    assert "camera_1" not in rb
    for i, ep in enumerate(episodes):
        got = rb.get_episode(i)
        np.testing.assert_array_equal(got["camera_0"], ep["camera0_rgb"])                # lossless JPEG XL
        pose = np.hstack([ep["robot0_eef_pos"], ep["robot0_eef_rot_axis_angle"]])
        np.testing.assert_array_equal(got["robot_eef_pose"], pose.astype(np.float32))
        gripper = 1000 * ep["robot0_gripper_width"] + 5
        np.testing.assert_array_equal(got["robot_gripper_pwm"], gripper.astype(np.float32))
        state = np.hstack([pose, gripper])
        np.testing.assert_array_equal(got["action"], np.vstack([state[1:], state[-1:]]).astype(np.float32))
        np.testing.assert_allclose(got["timestamp"], np.arange(len(pose)) / 20)
        meta = rb.episode_meta(i)
        assert (meta["operator"], meta["case"], meta["fps"]) == ("carol", 3, 20.0)
    assert "operator=" not in out and "start_time=0.0  (3 of 3 episodes)" in out and "no action" in out


@pytest.fixture
def our_buffer(tmp_path, rng):
    path = tmp_path / "ours.zarr"
    with ReplayBuffer.create(path) as rb:
        for i, n in enumerate(LENGTHS):
            rb.add_episode({"camera_0": smooth_frames(rng, n), "camera_1": rng.integers(0, 256, (n, *IMAGE_HW, 3), np.uint8),
                            "robot_eef_pose": rng.normal(size=(n, 6)).astype(np.float32),
                            "robot_gripper_pwm": rng.uniform(1000, 2000, (n, 1)).astype(np.float32),
                            "action": rng.normal(size=(n, 7)).astype(np.float32), "timestamp": 50.0 * i + 0.1 * np.arange(n)},
                           episode_meta(operator=["alice", "bob", "alice"][i], case=i, success=i != 1, arranger="dan"))
    return ReplayBuffer.open(path)


@pytest.mark.parametrize("codec", ["jpeg2k", "none"])
def test_export_dp_is_read_by_zarr_v2_and_imports_back_unchanged(our_buffer, tmp_path, capsys, codec):
    out = tmp_path / "export.zarr.zip"
    code, stdout, err = run(capsys, "export-dp", our_buffer.path, out, "--image-codec", codec)
    assert code == 0, err
    assert leftovers(tmp_path, "export.zarr.zip") == ["export.zarr.zip"]
    code, _, err = run(capsys, "export-dp", our_buffer.path, out)
    assert code == 2 and "already exists" in err
    root = zarr.open_group(ZipStore(out, mode="r"), mode="r", zarr_format=2)
    np.testing.assert_array_equal(root["meta/episode_ends"][:], our_buffer.episode_ends)
    for key in our_buffer.keys():
        np.testing.assert_array_equal(root[f"data/{key}"][:], our_buffer._read_all(key), err_msg=key)
    compressor = root["data/camera_0"].metadata.compressor
    assert (type(compressor).__name__, root["data/camera_0"].chunks[0]) == ({"jpeg2k": "Jpeg2k", "none": "NoneType"}[codec], 1)
    with zipfile.ZipFile(out) as z:                          # zarr 2's own file names
        assert "data/action/.zarray" in z.namelist() and "meta/episode_ends/.zarray" in z.namelist()
    assert run(capsys, "import-dp", out, tmp_path / "back.zarr")[0] == 0
    back = ReplayBuffer.open(tmp_path / "back.zarr")
    np.testing.assert_array_equal(back.episode_ends, our_buffer.episode_ends)
    for i in range(our_buffer.n_episodes):
        for key, value in our_buffer.get_episode(i).items():
            np.testing.assert_array_equal(back.get_episode(i)[key], value, err_msg=key)
        meta = back.episode_meta(i)
        assert meta.pop("imported_from")["episode"] == i and meta == our_buffer.episode_meta(i)


def _patch_zarray(path, **fields):
    meta = json.loads(path.read_text())
    meta.update(fields)
    path.write_text(json.dumps(meta))


def test_import_dp_refuses_existing_output_unless_forced(dp_zip, tmp_path, capsys):
    src, _ = dp_zip
    (tmp_path / "out.zarr").mkdir()
    code, _, err = run(capsys, "import-dp", src, tmp_path / "out.zarr")
    assert code == 2 and "already exists" in err and "--force" in err
    assert run(capsys, "import-dp", src, tmp_path / "out.zarr", "--force")[0] == 0
    assert ReplayBuffer.open(tmp_path / "out.zarr").n_episodes == 3
    assert leftovers(tmp_path, "out.zarr") == ["out.zarr"]


def _missing_pose(tmp_path, rng):
    eps = [{k: v for k, v in umi_episode(rng, 5).items() if k != "robot0_eef_rot_axis_angle"}]
    return write_zarr_v2_buffer(tmp_path / "src.zarr", eps, {}, zip_store=False)


def _unknown_codec(tmp_path, rng):
    src = write_zarr_v2_buffer(tmp_path / "src.zarr", [umi_episode(rng, 5)], {}, zip_store=False)
    _patch_zarray(src / "data/robot0_eef_pos/.zarray", compressor={"id": "made_up_codec"})
    return src


def _ends_not_increasing(tmp_path, rng):
    src = write_zarr_v2_buffer(tmp_path / "src.zarr", [umi_episode(rng, 5), umi_episode(rng, 5)], {}, zip_store=False)
    zarr.open_array(src / "meta/episode_ends", mode="r+", zarr_format=2)[:] = [6, 4]
    return src


def _ends_short(tmp_path, rng):
    src = write_zarr_v2_buffer(tmp_path / "src.zarr", [umi_episode(rng, 5), umi_episode(rng, 5)], {}, zip_store=False)
    zarr.open_array(src / "meta/episode_ends", mode="r+", zarr_format=2)[:] = [5, 9]
    return src


def _truncated_zip(tmp_path, rng):
    src = write_zarr_v2_buffer(tmp_path / "src.zarr.zip", [umi_episode(rng, 5)], {})
    data = src.read_bytes()
    src.write_bytes(data[: len(data) // 2])
    return src


@pytest.mark.parametrize(("make_source", "expected"), [
    (_missing_pose, ["no robot pose", "robot0_eef_rot_axis_angle", "--map robot_eef_pose"]),
    (_unknown_codec, ["data/robot0_eef_pos", "made_up_codec"]),
    (_ends_not_increasing, ["meta/episode_ends", "increase strictly", "element 1 is 4 after 6"]),
    (_ends_short, ["meta/episode_ends ends at row 9", "has 10 rows"]),
    (_truncated_zip, ["src.zarr.zip", "not a readable zip file"]),
], ids=["missing-key", "unknown-codec", "ends-not-increasing", "ends-mismatch", "truncated-zip"])
def test_bad_dp_input_is_one_clear_error_and_leaves_no_output(tmp_path, rng, capsys, make_source, expected):
    assert_import_dp_refuses(capsys, make_source(tmp_path, rng), tmp_path, expected)
