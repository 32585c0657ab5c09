"""import-dp / export-dp against Diffusion Policy's and UMI's own layouts and reading path:
- export-dp's zip is read under zarr 2 (.venv-zarr2, made by .ci/setup) with a JPEG 2000 codec of
  exactly DP's constructor, the way DP's ReplayBuffer.copy_from_store opens it;
- a DP real-robot dataset (replay_buffer.zarr with low-dim data only + videos/<episode>/<camera>.mp4,
  written by zarr and PyAV themselves) imports with its cameras, or is refused naming the file."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from diffusion_framework.data.replay_buffer import ReplayBuffer
from diffusion_framework.common.image import crop_to_aspect_and_resize
from helpers_data import episode_meta
from helpers_interop import (assert_import_dp_refuses, mean_abs_error, run, smooth_frames,
                             write_dp_real_dataset, write_dp_video)

ZARR2_PYTHON = Path(__file__).resolve().parents[1] / ".venv-zarr2/bin/python"
# The arguments of diffusion_policy/codecs/imagecodecs_numcodecs.py's Jpeg2k (DP 5ba07ac, UMI d095ba9).
DP_JPEG2K_ARGS = {"level", "codecformat", "colorspace", "tile", "reversible", "bitspersample", "resolutions",
                  "numthreads", "verbose"}

# Run by .venv-zarr2's Python: DP's codec class (its constructor verbatim, decode as DP's) registered
# over imagecodecs', then ReplayBuffer.copy_from_store(zarr.ZipStore(src, mode="r"), store=zarr.MemoryStore())
# as DP's and UMI's datasets call it, with its default chunks and compressors (every array copied as
# stored); every array is then decoded into OUT.npz.
DP_READER = '''
import sys

import imagecodecs
import numcodecs
import numpy as np
import zarr
from numcodecs.abc import Codec

assert zarr.__version__.startswith("2."), zarr.__version__


class Jpeg2k(Codec):
    codec_id = "imagecodecs_jpeg2k"

    def __init__(self, level=None, codecformat=None, colorspace=None, tile=None, reversible=None,
                 bitspersample=None, resolutions=None, numthreads=None, verbose=0):
        self.level, self.codecformat, self.colorspace = level, codecformat, colorspace
        self.tile = None if tile is None else tuple(tile)
        self.reversible, self.bitspersample, self.resolutions = reversible, bitspersample, resolutions
        self.numthreads, self.verbose = numthreads, verbose

    def encode(self, buf):
        raise NotImplementedError("this test only reads")

    def decode(self, buf, out=None):
        return imagecodecs.jpeg2k_decode(buf, verbose=self.verbose, numthreads=self.numthreads, out=out)


numcodecs.register_codec(Jpeg2k)


def copy_from_store(src_store, store):
    src_root = zarr.group(src_store)
    root = zarr.group(store=store)
    zarr.copy_store(source=src_store, dest=store, source_path="/meta", dest_path="/meta", if_exists="replace")
    root.create_group("data", overwrite=True)
    for key in src_root["data"].keys():
        value = src_root["data"][key]           # builds the array's codec from its stored config
        assert value.compressor is None or value.compressor.codec_id, key   # DP compares it to its own choice
        path = "/data/" + key
        zarr.copy_store(source=src_store, dest=store, source_path=path, dest_path=path, if_exists="replace")
    for key, value in root["data"].items():    # ReplayBuffer.__init__'s checks
        assert value.shape[0] == root["meta"]["episode_ends"][-1], key
    return root


src, out = sys.argv[1:]
with zarr.ZipStore(src, mode="r") as zip_store:
    root = copy_from_store(zip_store, zarr.MemoryStore())
arrays = {"data/" + k: v[:] for k, v in root["data"].items()}
np.savez(out, **arrays, **{"meta/episode_ends": root["meta"]["episode_ends"][:]})
for key, value in root["data"].items():
    print(key, type(value.compressor).__module__ + "." + type(value.compressor).__name__)
'''


def zarr2_python() -> Path:
    if not ZARR2_PYTHON.is_file():
        pytest.fail(f"{ZARR2_PYTHON} is missing: run `bash .ci/setup` (it creates .venv-zarr2 with zarr 2, "
                    "Diffusion Policy's reading path)")
    return ZARR2_PYTHON


def test_export_dp_opens_in_diffusion_policys_zarr2_reading_path(tmp_path, rng, capsys):
    python = zarr2_python()
    ours = tmp_path / "ours.zarr"
    with ReplayBuffer.create(ours) as rb:
        for i, n in enumerate((6, 4)):
            rb.add_episode({"camera_0": smooth_frames(rng, n), "camera_1": rng.integers(0, 256, (n, 24, 40, 3), np.uint8),
                            "robot_eef_pose": rng.normal(size=(n, 6)).astype(np.float32),
                            "robot_gripper_pwm": rng.uniform(1000, 2000, (n, 1)).astype(np.float32),
                            "action": rng.normal(size=(n, 7)).astype(np.float32), "timestamp": 10.0 * i + 0.1 * np.arange(n)},
                           episode_meta(case=i))
    out = tmp_path / "export.zarr.zip"
    code, _, err = run(capsys, "export-dp", ours, out)
    assert code == 0, err
    with zipfile.ZipFile(out) as z:
        compressor = json.loads(z.read("data/camera_0/.zarray"))["compressor"]
    assert compressor["id"] == "imagecodecs_jpeg2k" and set(compressor) - {"id"} == DP_JPEG2K_ARGS, compressor

    script = tmp_path / "dp_reader.py"
    script.write_text(DP_READER)
    proc = subprocess.run([str(python), str(script), str(out), str(tmp_path / "read.npz")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "camera_0 __main__.Jpeg2k" in proc.stdout and "camera_1 __main__.Jpeg2k" in proc.stdout, proc.stdout
    rb = ReplayBuffer.open(ours)
    with np.load(tmp_path / "read.npz", allow_pickle=False) as read:
        assert sorted(read.files) == sorted([f"data/{k}" for k in rb.keys()] + ["meta/episode_ends"])
        np.testing.assert_array_equal(read["meta/episode_ends"], rb.episode_ends)
        for key in rb.keys():   # lossless: DP decodes our very frames and numbers
            np.testing.assert_array_equal(read[f"data/{key}"], rb._read_all(key), err_msg=key)


# A DP real-robot dataset: 10 Hz steps with absolute timestamps, cameras 0 and 1 recorded at 30 fps as
# 48x64 (a wider aspect than the 24x24 we import at, so the centre crop matters).
STEPS, VIDEO_FPS, VIDEO_HW, SIZE = (8, 5), 30, (48, 64), (24, 24)
# Mean uint8 error of a step's frame after H.264 (yuv420p, crf 18: DP's recorder settings) and the resize:
# measured 2.1-2.3 on average and at most 3.0 on these frames (3 seeds), against at least 15 for the
# neighbouring video frames, so the bound also checks which frame a step got.
VIDEO_TOLERANCE = 5.0


def lowdim_episode(rng, n, t0):
    return {"robot_eef_pose": rng.normal(size=(n, 6)), "robot_joint": rng.normal(size=(n, 6)),
            "action": rng.normal(size=(n, 6)), "timestamp": t0 + 0.1 * np.arange(n)}


@pytest.fixture
def dp_real(tmp_path, rng):
    episodes = [lowdim_episode(rng, n, 1.7e9 + 60 * i) for i, n in enumerate(STEPS)]
    videos = [{c: smooth_frames(rng, 3 * n + 2, VIDEO_HW) for c in (0, 1)} for n in STEPS]   # the video runs a bit longer
    return write_dp_real_dataset(tmp_path / "pusht_real", episodes, videos, VIDEO_FPS), episodes, videos


def test_dp_real_dataset_imports_its_videos_as_cameras_aligned_to_the_steps(dp_real, tmp_path, capsys):
    root, episodes, videos = dp_real
    code, out, err = run(capsys, "import-dp", root, tmp_path / "out.zarr", "--video-size", "24x24")
    assert code == 0, err
    assert "camera_0 <- camera_0, camera_1 <- camera_1" in out and "videos/<episode>/<i>.mp4" in out, out
    assert "robot_joint" in out                                        # named as not imported
    rb = ReplayBuffer.open(tmp_path / "out.zarr")
    rb.validate()
    assert sorted(rb.keys()) == ["action", "camera_0", "camera_1", "robot_eef_pose", "robot_gripper_pwm", "timestamp"]
    for i, (ep, cams) in enumerate(zip(episodes, videos)):
        got = rb.get_episode(i)
        np.testing.assert_array_equal(got["timestamp"], ep["timestamp"])
        np.testing.assert_array_equal(got["robot_eef_pose"], ep["robot_eef_pose"].astype(np.float32))
        assert rb.episode_meta(i)["fps"] == 10.0
        for c, frames in cams.items():
            images = got[f"camera_{c}"]
            assert images.shape == (STEPS[i], *SIZE, 3) and images.dtype == np.uint8
            expected = np.stack([crop_to_aspect_and_resize(f, SIZE) for f in frames])
            for k in range(STEPS[i]):   # step k (at k / 10 s) is video frame 3k (at 3k / 30 s), not a neighbour
                errors = {j: mean_abs_error(images[k], expected[j]) for j in (3 * k - 1, 3 * k, 3 * k + 1) if j >= 0}
                assert errors[3 * k] < VIDEO_TOLERANCE and min(errors, key=errors.get) == 3 * k, (i, c, k, errors)
    # the same dataset named by its replay_buffer.zarr gives the same buffer
    assert run(capsys, "import-dp", root / "replay_buffer.zarr", tmp_path / "again.zarr", "--video-size", "24x24")[0] == 0
    again = ReplayBuffer.open(tmp_path / "again.zarr")
    for key in rb.keys():
        np.testing.assert_array_equal(again._read_all(key), rb._read_all(key), err_msg=key)


def test_a_dropped_video_frame_gives_the_step_the_next_frame(tmp_path, rng, capsys):
    frames = smooth_frames(rng, 12, VIDEO_HW)
    pts = [0, 1, 2, 5, 6, 7, 8, 9, 10, 11, 12, 13]   # frames 3 and 4 (0.1 s, 0.133 s) dropped by the recorder
    root = write_dp_real_dataset(tmp_path / "ds", [lowdim_episode(rng, 4, 0.0)], [{}])
    write_dp_video(root / "videos/0/0.mp4", frames, VIDEO_FPS, pts)
    code, _, err = run(capsys, "import-dp", root, tmp_path / "out.zarr", "--video-size", "24x24", "--map", "camera_1=")
    assert code == 0, err
    images = ReplayBuffer.open(tmp_path / "out.zarr").get_episode(0)["camera_0"]
    expected = np.stack([crop_to_aspect_and_resize(f, SIZE) for f in frames])
    # steps at 0, 0.1, 0.2, 0.3 s: frames at pts 0, 5 (the first after 0.1 s), 6 and 9, i.e. written frames 0, 3, 4, 7
    for k, j in enumerate((0, 3, 4, 7)):
        assert mean_abs_error(images[k], expected[j]) < VIDEO_TOLERANCE, (k, j)


def _missing_video(root: Path) -> Path:
    (root / "videos/1/1.mp4").unlink()
    return root


def _short_video(root: Path) -> Path:
    write_dp_video(root / "videos/0/1.mp4", smooth_frames(np.random.default_rng(1), 7, VIDEO_HW), VIDEO_FPS)
    return root


def _no_videos(root: Path) -> Path:
    shutil.rmtree(root / "videos")
    return root / "replay_buffer.zarr"


def _missing_episode_folder(root: Path) -> Path:
    shutil.rmtree(root / "videos/1")
    return root


def _not_a_video(root: Path) -> Path:
    (root / "videos/1/0.mp4").write_bytes(b"not an mp4")
    return root


def _video_outside(root: Path) -> Path:
    outside = write_dp_video(root.parent / "elsewhere.mp4", smooth_frames(np.random.default_rng(2), 30, VIDEO_HW), VIDEO_FPS)
    (root / "videos/0/0.mp4").unlink()
    (root / "videos/0/0.mp4").symlink_to(outside)
    return root


@pytest.mark.parametrize(("damage", "expected"), [
    (_missing_video, ["pusht_real/videos/1/1.mp4: missing", "camera 1's video of episode 1"]),
    (_missing_episode_folder, ["pusht_real/videos/1: missing", "episode 1's camera videos", "each of the 2 episodes"]),
    (_short_video, ["pusht_real/videos/0/1.mp4: its 7 frames", "cover 3 of the episode's 8 steps", "0.700 s"]),
    (_no_videos, ["pusht_real/videos: missing", "camera_0 or camera_1", "--map camera_0= --map camera_1="]),
    (_not_a_video, ["pusht_real/videos/1/0.mp4: not a readable video"]),
    (_video_outside, ["pusht_real/videos/0/0.mp4: leads outside the dataset"]),
], ids=["missing-video", "missing-episode-folder", "fewer-frames-than-steps", "no-videos", "not-a-video",
        "video-outside"])
def test_dp_real_dataset_with_videos_that_do_not_match_is_refused_naming_the_file(dp_real, tmp_path, capsys,
                                                                                 damage, expected):
    assert_import_dp_refuses(capsys, damage(dp_real[0]), tmp_path, expected)
