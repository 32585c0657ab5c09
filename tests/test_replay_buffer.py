"""ReplayBuffer: round trips, metadata, recovery of interrupted appends, clear errors."""
from __future__ import annotations

import json

import numpy as np
import pytest
import zarr

from diffusion_framework.data.codecs import ChunkReader, image_codec_available
from diffusion_framework.data.replay_buffer import (
    BufferLockedError,
    EpisodeDataError,
    EpisodeMetaError,
    NotAReplayBufferError,
    ReplayBuffer,
    ReplayBufferError,
    ReplayBufferNotFoundError,
)
from helpers_data import assert_episode_equal, episode_meta, make_episode


@pytest.fixture
def episodes(rng):
    return [make_episode(rng, n, t0=10.0 * i) for i, n in enumerate((7, 3, 12))]


@pytest.fixture
def buffer_path(tmp_path, episodes):
    path = tmp_path / "task.zarr"
    with ReplayBuffer.create(path) as rb:
        for i, ep in enumerate(episodes):
            rb.add_episode(ep, episode_meta(case=i, operator=["alice", "bob", "alice"][i]))
    return path


def test_round_trip_on_disk(buffer_path, episodes):
    rb = ReplayBuffer.open(buffer_path)
    assert rb.n_episodes == 3 and len(rb) == 3
    assert rb.n_steps == 22
    assert rb.keys() == sorted(episodes[0])
    assert rb.episode_slice(1) == slice(7, 10)
    np.testing.assert_array_equal(rb.episode_ends, [7, 10, 22])
    for i, ep in enumerate(episodes):
        assert_episode_equal(rb.get_episode(i), ep)
    assert rb.get_episode(-1, keys=["action"])["action"].shape == (12, 7)
    assert rb.episode_meta(1)["operator"] == "bob" and rb.episode_meta(2)["case"] == 2


def test_layout_follows_the_contract(buffer_path):
    root = zarr.open_group(str(buffer_path), mode="r")
    np.testing.assert_array_equal(root["meta/episode_ends"][:], [7, 10, 22])
    assert root["data/camera_0"].chunks == (1, 12, 16, 3)
    assert root["data/timestamp"].dtype == np.float64 and root["data/action"].dtype == np.float32
    info = ReplayBuffer.open(buffer_path).array_info()
    assert info["camera_1"]["shape"] == (22, 12, 16, 3) and "lz4" in info["camera_1"]["compressor"]


def test_metadata_keeps_extras_and_types(tmp_path, rng):
    with ReplayBuffer.create(tmp_path / "m.zarr") as rb:
        rb.add_episode(make_episode(rng, 4), episode_meta(case=np.int64(3), success=np.bool_(False),
                                                          notes="spilled", extra={"lap": [1, 2]}))
    meta = ReplayBuffer.open(tmp_path / "m.zarr").episode_meta(0)
    assert meta["case"] == 3 and type(meta["case"]) is int
    assert meta["success"] is False
    assert meta["notes"] == "spilled" and meta["extra"] == {"lap": [1, 2]}
    json.dumps(meta)


def test_memory_buffer_matches_disk(buffer_path, episodes, rng):
    disk = ReplayBuffer.open(buffer_path)
    mem = disk.to_memory()
    assert mem.is_in_memory and mem.n_episodes == 3 and mem.n_steps == disk.n_steps
    for i, ep in enumerate(episodes):
        assert_episode_equal(mem.get_episode(i), ep)
    extra = make_episode(rng, 5)
    assert mem.add_episode(extra, episode_meta()) == 3
    assert_episode_equal(mem.get_episode(3), extra)
    assert disk.n_episodes == 3  # the disk buffer is untouched
    mem.drop_last_episode()
    assert mem.n_episodes == 3 and mem.n_steps == 22
    subset = disk.to_memory(keys=["action", "camera_0"], episodes=[2, 0])
    assert subset.keys() == ["action", "camera_0"] and subset.n_episodes == 2
    np.testing.assert_array_equal(subset.episode_ends, [12, 19])
    np.testing.assert_array_equal(subset.get_episode(0)["camera_0"], episodes[2]["camera_0"])
    np.testing.assert_array_equal(subset.get_episode(1)["action"], episodes[0]["action"])
    assert subset.episode_meta(0)["case"] == 2


def test_drop_last_episode_then_append(buffer_path, episodes, rng):
    with ReplayBuffer.open(buffer_path, mode="a") as rb:
        rb.drop_last_episode()
        assert rb.n_episodes == 2 and rb.n_steps == 10
    rb = ReplayBuffer.open(buffer_path)
    assert rb.n_episodes == 2 and rb.n_steps == 10
    new = make_episode(rng, 4, t0=99.0)
    with ReplayBuffer.open(buffer_path, mode="a") as rb:
        assert rb.add_episode(new, episode_meta(case=9)) == 2
    rb = ReplayBuffer.open(buffer_path)
    assert_episode_equal(rb.get_episode(0), episodes[0])
    assert_episode_equal(rb.get_episode(2), new)
    assert rb.episode_meta(2)["case"] == 9 and rb.n_steps == 14


def test_interrupted_append_is_ignored_then_overwritten(buffer_path, episodes, rng):
    """Simulate a writer killed after writing arrays (step 1) and the metadata (step 2), and
    after growing episode_ends without writing its slot: none of it may count."""
    root = zarr.open_group(str(buffer_path), mode="r+")
    for key in ("camera_0", "action"):
        arr = root[f"data/{key}"]
        arr.resize((40, *arr.shape[1:]))
        arr[22:40] = 7
    root["meta"].attrs["episodes"] = [*root["meta"].attrs["episodes"], episode_meta(operator="ghost")]
    root["meta/episode_ends"].resize((4,))
    rb = ReplayBuffer.open(buffer_path)
    assert rb.n_episodes == 3 and rb.n_steps == 22 and rb.uncommitted_rows > 0
    with ReplayBuffer.open(buffer_path, mode="a") as rb:
        new = make_episode(rng, 5, t0=50.0)
        assert rb.add_episode(new, episode_meta(operator="carol")) == 3
    rb = ReplayBuffer.open(buffer_path)
    assert rb.n_episodes == 4 and rb.n_steps == 27 and rb.uncommitted_rows == 0
    assert_episode_equal(rb.get_episode(3), new)
    assert rb.episode_meta(3)["operator"] == "carol"
    for i, ep in enumerate(episodes):
        assert_episode_equal(rb.get_episode(i), ep)
    rb.validate()


def test_interrupted_first_append_with_another_layout(tmp_path, rng):
    """Arrays left by a killed first append may have other keys/shapes: the real first episode wins."""
    path = tmp_path / "first.zarr"
    ReplayBuffer.create(path).close()
    data = zarr.open_group(str(path), mode="r+")["data"]
    data.create_array("camera_0", shape=(9, 8, 8, 3), dtype="uint8")
    data.create_array("junk", shape=(9, 2), dtype="float64")
    data.create_array("action", shape=(9, 7), dtype="float64")
    assert ReplayBuffer.open(path).n_episodes == 0
    ep = make_episode(rng, 5)
    with ReplayBuffer.open(path, mode="a") as rb:
        rb.add_episode(ep, episode_meta())
    rb = ReplayBuffer.open(path)
    assert rb.keys() == sorted(ep) and rb.schema()["action"] == ((7,), "float32")
    assert_episode_equal(rb.get_episode(0), ep)


def test_failed_add_leaves_buffer_unchanged(buffer_path, episodes, rng):
    with ReplayBuffer.open(buffer_path, mode="a") as rb:
        bad = make_episode(rng, 4)
        bad["robot_eef_pose"][2, 1] = np.nan
        with pytest.raises(EpisodeDataError, match="robot_eef_pose.*NaN"):
            rb.add_episode(bad, episode_meta())
        assert rb.n_episodes == 3
        rb.add_episode(make_episode(rng, 2), episode_meta())
    assert ReplayBuffer.open(buffer_path).n_episodes == 4


def _bad(rng, key, value):
    ep = make_episode(rng, 4)
    ep[key] = value
    return ep


@pytest.mark.parametrize("mutate, match", [
    (lambda ep, rng: ep.pop("action"), r"missing \['action'\]"),
    (lambda ep, rng: ep.update(force=np.zeros((4, 3), np.float32)), r"unexpected \['force'\]"),
    (lambda ep, rng: ep.update(camera_0=np.zeros((4, 12, 15, 3), np.uint8)), r"'camera_0' rows must have shape \(12, 16, 3\)"),
    (lambda ep, rng: ep.update(camera_1=np.zeros((4, 12, 16, 3), np.float32)), r"'camera_1' must be uint8"),
    (lambda ep, rng: ep.update(robot_eef_pose=np.zeros((4, 6), np.int32)), r"'robot_eef_pose' must be floating"),
    (lambda ep, rng: ep.update(action=np.zeros((4, 6), np.float32)), r"'action' must have shape \(T, 7\)"),
    (lambda ep, rng: ep.update(action=np.zeros((5, 7), np.float32)), r"different lengths.*'action': 5"),
    (lambda ep, rng: ep["robot_gripper_pwm"].__setitem__((0, 0), np.inf), r"'robot_gripper_pwm' contains NaN/inf"),
    (lambda ep, rng: ep["timestamp"].__setitem__(2, 0.0), r"'timestamp' must increase strictly; row 2"),
])
def test_bad_episode_data_is_rejected_with_the_key(buffer_path, rng, mutate, match):
    ep = make_episode(rng, 4)
    mutate(ep, rng)
    with ReplayBuffer.open(buffer_path, mode="a") as rb:
        with pytest.raises(EpisodeDataError, match=match):
            rb.add_episode(ep, episode_meta())
        assert rb.n_episodes == 3


@pytest.mark.parametrize("meta, match", [
    ({k: v for k, v in episode_meta().items() if k != "operator"}, r"missing \['operator'\]"),
    (episode_meta(case="3"), r"'case' must be an integer"),
    (episode_meta(fps=0.0), r"'fps' must be a finite number > 0"),
    (episode_meta(operator=""), r"'operator' must be a non-empty string"),
    (episode_meta(success="yes"), r"'success' must be a bool"),
    (episode_meta(blob=object()), r"'blob' is not JSON-serialisable"),
])
def test_bad_metadata_is_rejected(tmp_path, rng, meta, match):
    with ReplayBuffer.create(tmp_path / "x.zarr") as rb:
        with pytest.raises(EpisodeMetaError, match=match):
            rb.add_episode(make_episode(rng, 3), meta)
        assert rb.n_episodes == 0


def test_paths_that_are_not_buffers(tmp_path):
    with pytest.raises(ReplayBufferNotFoundError, match="does not exist") as err:
        ReplayBuffer.open(tmp_path / "missing.zarr", mode="a")
    assert isinstance(err.value, FileNotFoundError)
    (tmp_path / "plain").mkdir()
    with pytest.raises(NotAReplayBufferError, match="not a replay buffer"):
        ReplayBuffer.open(tmp_path / "plain")
    zarr.create_array(str(tmp_path / "array.zarr"), shape=(3,), dtype="f4")
    with pytest.raises(NotAReplayBufferError):
        ReplayBuffer.open(tmp_path / "array.zarr", mode="a")
    zarr.open_group(str(tmp_path / "group.zarr"), mode="w").require_group("data")
    with pytest.raises(NotAReplayBufferError, match=r"missing \['meta', 'meta/episode_ends'\]"):
        ReplayBuffer.open(tmp_path / "group.zarr")
    with pytest.raises(ValueError, match="mode"):
        ReplayBuffer.open(tmp_path / "plain", mode="w")


def test_create_refuses_existing_and_create_or_open_appends(tmp_path, rng):
    path = tmp_path / "c.zarr"
    with ReplayBuffer.create_or_open(path) as rb:
        rb.add_episode(make_episode(rng, 3), episode_meta())
    with pytest.raises(ReplayBufferError, match="already exists"):
        ReplayBuffer.create(path)
    with ReplayBuffer.create_or_open(path) as rb:
        assert rb.n_episodes == 1
        rb.add_episode(make_episode(rng, 3), episode_meta())
    assert ReplayBuffer.open(path).n_episodes == 2
    assert ReplayBuffer.create(path, overwrite=True).n_episodes == 0


def test_read_only_and_single_writer(buffer_path, rng):
    ro = ReplayBuffer.open(buffer_path)
    with pytest.raises(ReplayBufferError, match="read-only"):
        ro.add_episode(make_episode(rng, 3), episode_meta())
    writer = ReplayBuffer.open(buffer_path, mode="a")
    with pytest.raises(BufferLockedError, match="already open for writing"):
        ReplayBuffer.open(buffer_path, mode="a")
    writer.close()
    ReplayBuffer.open(buffer_path, mode="a").close()


def test_merge(tmp_path, buffer_path, episodes, rng):
    other = ReplayBuffer.in_memory()
    extra = make_episode(rng, 6)
    other.add_episode(extra, episode_meta(task="block_pick"))
    merged = ReplayBuffer.merge([buffer_path, other], tmp_path / "merged.zarr", progress=False)
    assert merged.n_episodes == 4 and merged.n_steps == 28
    assert_episode_equal(merged.get_episode(1), episodes[1])
    assert_episode_equal(merged.get_episode(3), extra)
    assert merged.episode_meta(3)["task"] == "block_pick"
    assert merged.episode_meta(0)["merged_from"] == {"source": str(buffer_path), "episode": 0}
    wrong = ReplayBuffer.in_memory()
    wrong.add_episode(make_episode(rng, 3, image_size=(8, 8)), episode_meta())
    with pytest.raises(EpisodeDataError, match="cannot merge"):
        ReplayBuffer.merge([buffer_path, wrong], None, progress=False)


def test_validate_detects_corruption(buffer_path):
    ReplayBuffer.open(buffer_path).validate()
    arr = zarr.open_group(str(buffer_path), mode="r+")["data/action"]
    arr[5, 2] = np.nan
    with pytest.raises(ReplayBufferError, match=r"'action' contains NaN/inf at rows \[5\]"):
        ReplayBuffer.open(buffer_path).validate()


def test_foreign_buffer_without_metadata_opens(tmp_path):
    """A Diffusion-Policy-style buffer (episode_ends, no per-episode metadata) is readable."""
    root = zarr.open_group(str(tmp_path / "dp.zarr"), mode="w")
    root.require_group("data").create_array("action", data=np.arange(10, dtype=np.float32).reshape(5, 2))
    root.require_group("meta").create_array("episode_ends", data=np.array([2, 5], dtype=np.int64))
    rb = ReplayBuffer.open(tmp_path / "dp.zarr")
    assert rb.n_episodes == 2 and rb.episode_meta(1) == {}
    np.testing.assert_array_equal(rb.get_episode(1)["action"], [[4, 5], [6, 7], [8, 9]])


@pytest.mark.parametrize("compressor, chunk_frames", [
    ("lz4", 1), ("zstd", 4), ("none", 3),
    pytest.param("jpegxl", 1, marks=pytest.mark.skipif(not image_codec_available("jpegxl"), reason="no JPEG-XL")),
    pytest.param("jpeg2k", 2, marks=pytest.mark.skipif(not image_codec_available("jpeg2k"), reason="no JPEG 2000")),
])
def test_image_compressors_are_lossless(tmp_path, rng, compressor, chunk_frames):
    path = tmp_path / f"{compressor}.zarr"
    ep = make_episode(rng, 7)
    ep["camera_0"][3] = 0  # an all-fill-value chunk zarr does not write to disk
    with ReplayBuffer.create(path, image_compressor=compressor, image_chunk_frames=chunk_frames) as rb:
        rb.add_episode(ep, episode_meta())
    rb = ReplayBuffer.open(path)
    assert_episode_equal(rb.get_episode(0), ep)
    arr = zarr.open_group(str(path), mode="r")["data/camera_0"]
    reader = ChunkReader(arr)
    assert reader.direct
    for start, stop in [(0, 1), (2, 5), (3, 4), (0, 7), (6, 7)]:
        np.testing.assert_array_equal(reader.read(start, stop), arr[start:stop])
    rows = np.array([[6, 0, 3], [3, 3, 1]])
    np.testing.assert_array_equal(reader.take(rows), ep["camera_0"][rows])
    via_zarr = ChunkReader(arr, direct=False)
    assert not via_zarr.direct
    np.testing.assert_array_equal(via_zarr.take(rows), ep["camera_0"][rows])
    np.testing.assert_array_equal(via_zarr.read(2, 6), ep["camera_0"][2:6])


def test_unknown_compressor_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="unknown image compressor 'gif'"):
        ReplayBuffer.create(tmp_path / "g.zarr", image_compressor="gif")
