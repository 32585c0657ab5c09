"""SequenceSampler windows/padding, EpisodeDataset items, splits, filters, multi-buffer sets."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from diffusion_framework.data import EpisodeDataset, ReplayBuffer, SequenceSampler, raw_obs_to_policy_obs
from diffusion_framework.data.codecs import NumpyReader
from diffusion_framework.data.dataset import DatasetConfigError, cap_episodes, split_episodes
from diffusion_framework.data.obs import ObsSpecError, images_to_float
from helpers_data import IMAGE_SIZE, SHAPE_META, episode_meta, make_episode

OPERATORS = ["alice", "bob", "carol", "alice", "bob", "alice", "alice", "bob", "carol", "alice"]


@pytest.fixture
def buffer_path(tmp_path, rng):
    path = tmp_path / "pick_place.zarr"
    with ReplayBuffer.create(path) as rb:
        for i, op in enumerate(OPERATORS):
            rb.add_episode(make_episode(rng, 6 + i, t0=100.0 * i),
                           episode_meta(operator=op, case=i % 3, camera_setup="A" if i < 7 else "B"))
    return path


def test_sampler_windows_and_edge_padding():
    ends = np.array([5, 12])  # episodes of 5 and 7 steps
    s = SequenceSampler(ends, horizon=4, n_obs_steps=2, n_action_steps=3)
    # starts from -pad_before=-1 to L - H + pad_after = L - 2
    assert len(s) == (5 - 2 + 1 + 1) + (7 - 2 + 1 + 1)
    assert s.window(0) == (0, -1)
    np.testing.assert_array_equal(s.rows(0), [0, 0, 1, 2])           # first frame repeated
    np.testing.assert_array_equal(s.rows(0, 2), [0, 0])              # obs: only n_obs_steps
    last_first_episode = 4
    np.testing.assert_array_equal(s.rows(last_first_episode), [3, 4, 4, 4])   # last frame repeated
    np.testing.assert_array_equal(s.rows(5), [5, 5, 6, 7])           # second episode starts at row 5
    np.testing.assert_array_equal(s.rows(len(s) - 1), [10, 11, 11, 11])
    reader = NumpyReader(np.arange(12) * 10)
    window = s.sample(5, {"x": (reader, None), "o": (reader, 2)})
    np.testing.assert_array_equal(window["x"], [50, 50, 60, 70])
    np.testing.assert_array_equal(window["o"], [50, 50])
    batch = s.sample([0, 5, len(s) - 1], {"x": (reader, None)})["x"]
    np.testing.assert_array_equal(batch, [[0, 0, 10, 20], [50, 50, 60, 70], [100, 110, 110, 110]])


def test_short_episodes_are_reported_not_dropped_silently():
    ends = np.array([2, 10, 13])
    with pytest.warns(UserWarning, match=r"2 episode\(s\) too short.*need >= 6 steps.*\[0, 2\]"):
        s = SequenceSampler(ends, horizon=8, n_obs_steps=2, n_action_steps=2)
    assert s.skipped_episodes == [0, 2] and s.episodes == [1]
    assert all(s.window(i)[0] == 1 for i in range(len(s)))


def test_sampler_rejects_bad_sizes():
    with pytest.raises(ValueError, match="n_obs_steps"):
        SequenceSampler(np.array([10]), horizon=4, n_obs_steps=5, n_action_steps=2)


def test_item_is_the_contract_and_matches_the_buffer(buffer_path):
    ds = EpisodeDataset(buffer_path, SHAPE_META, horizon=8, n_obs_steps=2, n_action_steps=4)
    rb = ReplayBuffer.open(buffer_path)
    item = ds[3]
    h, w = IMAGE_SIZE
    assert set(item) == {"obs", "action"} and set(item["obs"]) == {"camera_0", "camera_1", "state"}
    assert item["obs"]["camera_0"].shape == (2, 3, h, w) and item["obs"]["camera_0"].dtype == torch.float32
    assert item["obs"]["state"].shape == (2, 7) and item["action"].shape == (8, 7)
    ep, start = ds.samplers[0].window(3)
    episode = rb.get_episode(ep)
    rows = np.clip(np.arange(start, start + 8), 0, len(episode["action"]) - 1)
    np.testing.assert_array_equal(item["action"].numpy(), episode["action"][rows])
    np.testing.assert_array_equal(item["obs"]["camera_1"].numpy(),
                                  episode["camera_1"][rows[:2]].transpose(0, 3, 1, 2).astype(np.float32) / 255)
    state = np.concatenate([episode["robot_eef_pose"], episode["robot_gripper_pwm"]], axis=1)[rows[:2]]
    np.testing.assert_array_equal(item["obs"]["state"].numpy(), state)
    assert 0.0 <= item["obs"]["camera_0"].min() and item["obs"]["camera_0"].max() <= 1.0


@pytest.mark.parametrize("split", ["train", "val"])
def test_in_memory_and_disk_modes_agree(buffer_path, split):
    kwargs = dict(horizon=6, n_obs_steps=3, n_action_steps=2, split=split, val_ratio=0.3, seed=3,
                  filters={"camera_setup": "A"})
    mem = EpisodeDataset(buffer_path, SHAPE_META, in_memory=True, **kwargs)
    disk = EpisodeDataset(buffer_path, SHAPE_META, in_memory=False, **kwargs)
    assert mem.episodes == disk.episodes and len(mem) == len(disk) > 0
    assert mem.buffers[0].n_episodes == len(mem.episodes)     # only the selected episodes are loaded
    for i in range(len(mem)):
        a, b = mem[i], disk[i]
        torch.testing.assert_close(a["action"], b["action"], rtol=0, atol=0)
        for key in a["obs"]:
            torch.testing.assert_close(a["obs"][key], b["obs"][key], rtol=0, atol=0)
    np.testing.assert_array_equal(mem.get_all_actions(), disk.get_all_actions())


def test_uint8_images_convert_to_the_same_floats(buffer_path):
    kwargs = dict(horizon=6, n_obs_steps=2, n_action_steps=2)
    ref = EpisodeDataset(buffer_path, SHAPE_META, **kwargs)
    small = EpisodeDataset(buffer_path, SHAPE_META, image_dtype="uint8", **kwargs)
    a, b = ref[4], small[4]
    assert b["obs"]["camera_0"].dtype == torch.uint8 and b["obs"]["camera_0"].shape == a["obs"]["camera_0"].shape
    torch.testing.assert_close(images_to_float(b["obs"]["camera_0"]), a["obs"]["camera_0"], rtol=0, atol=0)
    torch.testing.assert_close(b["obs"]["state"], a["obs"]["state"], rtol=0, atol=0)
    with pytest.raises(DatasetConfigError, match="image_dtype"):
        EpisodeDataset(buffer_path, SHAPE_META, image_dtype="float16", **kwargs)


def test_split_is_by_episode_seeded_and_disjoint(buffer_path):
    kwargs = dict(horizon=4, n_obs_steps=2, n_action_steps=2, val_ratio=0.3, seed=7)
    train = EpisodeDataset(buffer_path, SHAPE_META, split="train", **kwargs)
    val = EpisodeDataset(buffer_path, SHAPE_META, split="val", **kwargs)
    train_eps, val_eps = {e for _, e in train.episodes}, {e for _, e in val.episodes}
    assert len(val_eps) == 3 and train_eps.isdisjoint(val_eps) and train_eps | val_eps == set(range(10))
    assert {e for _, e in EpisodeDataset(buffer_path, SHAPE_META, split="val", **kwargs).episodes} == val_eps
    other = EpisodeDataset(buffer_path, SHAPE_META, split="val", **{**kwargs, "seed": 8})
    assert {e for _, e in other.episodes} != val_eps
    a, b = split_episodes(10, 0.0, 0)
    assert len(a) == 10 and len(b) == 0
    with pytest.raises(DatasetConfigError, match="val_ratio"):
        split_episodes(10, 1.0, 0)


def test_max_episodes_takes_a_seeded_nested_subset_before_the_split(buffer_path):
    kwargs = dict(horizon=4, n_obs_steps=2, n_action_steps=2, val_ratio=0.25, seed=7)
    chosen = {}
    for cap in (4, 8, 100):
        train = EpisodeDataset(buffer_path, SHAPE_META, split="train", max_episodes=cap, **kwargs)
        val = EpisodeDataset(buffer_path, SHAPE_META, split="val", max_episodes=cap, **kwargs)
        chosen[cap] = set(train.split_ids[0]) | set(val.split_ids[0])
        assert set(train.split_ids[0]).isdisjoint(val.split_ids[0])
    assert len(chosen[4]) == 4 and len(chosen[8]) == 8 and chosen[100] == set(range(10))
    assert chosen[4] < chosen[8]  # nested: a smaller budget of demonstrations is a subset of a larger one
    assert cap_episodes(list(range(10)), 4, 7) == cap_episodes(list(range(10)), 4, 7)
    assert cap_episodes(list(range(10)), 4, 7) != cap_episodes(list(range(10)), 4, 8)
    with pytest.raises(DatasetConfigError, match="max_episodes must be >= 1"):
        cap_episodes(list(range(10)), 0, 7)


def test_normalizer_data_comes_from_the_selected_episodes_only(buffer_path):
    ds = EpisodeDataset(buffer_path, SHAPE_META, horizon=4, n_obs_steps=2, n_action_steps=2, val_ratio=0.3, seed=1)
    rb = ReplayBuffer.open(buffer_path)
    eps = [e for _, e in ds.episodes]
    expected = np.concatenate([rb.get_episode(e)["action"] for e in eps])
    np.testing.assert_array_equal(ds.get_all_actions(), expected)
    states = ds.get_all_states()
    assert states.shape == (len(expected), 7) and states.dtype == np.float32
    np.testing.assert_array_equal(states[:, 6], np.concatenate([rb.get_episode(e)["robot_gripper_pwm"][:, 0] for e in eps]))


def test_filters(buffer_path):
    kwargs = dict(horizon=4, n_obs_steps=2, n_action_steps=2)
    alice = EpisodeDataset(buffer_path, SHAPE_META, filters={"operator": "alice"}, **kwargs)
    assert [e for _, e in alice.episodes] == [i for i, op in enumerate(OPERATORS) if op == "alice"]
    mixed = EpisodeDataset(buffer_path, SHAPE_META, filters=OmegaConf.create({"case": [0, 2], "camera_setup": "A"}),
                           **kwargs)
    assert [e for _, e in mixed.episodes] == [i for i in range(7) if i % 3 in (0, 2)]
    with pytest.raises(DatasetConfigError, match="unknown filter 'operater'"):
        EpisodeDataset(buffer_path, SHAPE_META, filters={"operater": "alice"}, **kwargs)
    with pytest.raises(DatasetConfigError, match="no training windows"):
        EpisodeDataset(buffer_path, SHAPE_META, filters={"operator": "nobody"}, **kwargs)


def test_short_episodes_reach_the_dataset(buffer_path):
    with pytest.warns(UserWarning, match="too short"):
        ds = EpisodeDataset(buffer_path, SHAPE_META, horizon=12, n_obs_steps=1, n_action_steps=1)
    assert ds.skipped_episodes == [(str(buffer_path), i) for i in range(6)]  # lengths 6..11 < 12


def test_multi_buffer_dataset(buffer_path, tmp_path, rng):
    second = tmp_path / "block_pick.zarr"
    with ReplayBuffer.create(second) as rb:
        for i in range(3):
            rb.add_episode(make_episode(rng, 9), episode_meta(task="block_pick"))
    kwargs = dict(horizon=4, n_obs_steps=2, n_action_steps=2)
    one = EpisodeDataset(buffer_path, SHAPE_META, **kwargs)
    both = EpisodeDataset([buffer_path, second], SHAPE_META, **kwargs)
    assert len(both) == len(one) + 3 * (9 - 4 + 1 + 1 + 1)
    np.testing.assert_array_equal(both[len(one)]["action"].numpy(),
                                  np.repeat(ReplayBuffer.open(second).get_episode(0)["action"][:3], [2, 1, 1], axis=0))
    assert len(both.get_all_actions()) == ReplayBuffer.open(buffer_path).n_steps + 27
    with pytest.raises(IndexError):
        both[len(both)]
    order = [len(one) + 2, 0, len(one) + 2, 5, -1]
    batch = both.__getitems__(order)        # what the DataLoader calls: mixed buffers, repeats
    for item, i in zip(batch, order):
        torch.testing.assert_close(item["action"], both[i]["action"], rtol=0, atol=0)
        torch.testing.assert_close(item["obs"]["camera_1"], both[i]["obs"]["camera_1"], rtol=0, atol=0)


def test_missing_keys_are_named(buffer_path):
    meta = {**SHAPE_META, "obs": {**SHAPE_META["obs"], "camera_2": {"type": "rgb"}}}
    with pytest.raises(ObsSpecError, match=r"\.zarr lacks key\(s\) \['camera_2'\] that shape_meta needs"):
        EpisodeDataset(buffer_path, meta, horizon=4, n_obs_steps=2, n_action_steps=2)


def test_dataloader_with_workers_matches_direct_indexing(buffer_path):
    ds = EpisodeDataset(buffer_path, SHAPE_META, horizon=4, n_obs_steps=2, n_action_steps=2, in_memory=False)
    loader = torch.utils.data.DataLoader(ds, batch_size=5, num_workers=2, shuffle=False)
    batch = next(iter(loader))
    assert batch["obs"]["camera_0"].shape == (5, 2, 3, *IMAGE_SIZE)
    torch.testing.assert_close(batch["action"], torch.stack([ds[i]["action"] for i in range(5)]), rtol=0, atol=0)


def test_task_config_shape_meta_works(buffer_path, repo_root):
    cfg = OmegaConf.load(f"{repo_root}/conf/task/pick_place.yaml")
    ds = EpisodeDataset(buffer_path, cfg.shape_meta, horizon=4, n_obs_steps=2, n_action_steps=2)
    assert ds[0]["obs"]["state"].shape == (2, 7)


def test_raw_obs_to_policy_obs_any_leading_dims(rng):
    raw = {"camera_0": rng.integers(0, 256, (3, 2, 12, 16, 3), dtype=np.uint8),
           "camera_1": np.full((3, 2, 12, 16, 3), 255, np.uint8),
           "robot_eef_pose": np.ones((3, 2, 6)), "robot_gripper_pwm": np.zeros((3, 2, 1))}
    obs = raw_obs_to_policy_obs(raw, SHAPE_META)
    assert obs["camera_0"].shape == (3, 2, 3, 12, 16) and obs["camera_0"].dtype == np.float32
    assert obs["camera_1"].max() == 1.0 and obs["state"].shape == (3, 2, 7)
    np.testing.assert_array_equal(obs["camera_0"][1, 0, 2], raw["camera_0"][1, 0, :, :, 2].astype(np.float32) / 255)
    with pytest.raises(ObsSpecError, match=r"'camera_1' must be uint8"):
        raw_obs_to_policy_obs({**raw, "camera_1": raw["camera_1"].astype(np.float32)}, SHAPE_META)
    with pytest.raises(ObsSpecError, match=r"the raw observation lacks key\(s\) \['robot_gripper_pwm'\]"):
        raw_obs_to_policy_obs({k: v for k, v in raw.items() if k != "robot_gripper_pwm"}, SHAPE_META)
    with pytest.raises(ObsSpecError, match=r"shape_meta expects \(7,\)"):
        raw_obs_to_policy_obs({**raw, "robot_gripper_pwm": np.zeros((3, 2, 2))}, SHAPE_META)


def test_low_dim_windows_are_the_training_windows_without_images(buffer_path):
    ds = EpisodeDataset(buffer_path, SHAPE_META, horizon=4, n_obs_steps=2, n_action_steps=2, val_ratio=0.3, seed=1)
    windows = ds.low_dim_windows()
    assert sorted(windows) == ["action", "state"]
    assert windows["action"].shape == (len(ds), 4, 7) and windows["state"].shape == (len(ds), 2, 7)
    for i in [0, 7, len(ds) - 1]:
        item = ds[i]
        np.testing.assert_array_equal(windows["action"][i], item["action"].numpy())
        np.testing.assert_array_equal(windows["state"][i], item["obs"]["state"].numpy())
