"""Import / export safety: outputs never replace the current directory, the source or foreign files,
and foreign datasets are data (episode tables checked, path templates parsed and kept inside the
dataset, declared array shapes checked against the chunks actually stored)."""
from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pyarrow.parquet as pq
import pytest
import zarr

from diffusion_framework.data.__main__ import main
from diffusion_framework.data.replay_buffer import ReplayBuffer
from helpers_data import episode_meta
from helpers_interop import leftovers, smooth_frames, write_lerobot_v3, write_zarr_v2_buffer

LENGTHS = (8, 8, 8)   # equal lengths: a duplicated episode_index would pass every length check


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def run_subprocess(*argv, memory_gib: int | None = None, script: str | None = None):
    """The CLI in a fresh process (`script` in place of `python -m diffusion_framework.data`), its
    address space limited to `memory_gib` so that a runaway allocation fails instead of swapping."""
    limit = None if memory_gib is None else (lambda: resource.setrlimit(resource.RLIMIT_AS, (memory_gib << 30,) * 2))
    command = [sys.executable, "-c", script] if script else [sys.executable, "-m", "diffusion_framework.data"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    return subprocess.run([*command, *map(str, argv)], capture_output=True, text=True, timeout=300,
                          preexec_fn=limit, env=env)


def one_error_line(err: str, *expected: str) -> None:
    assert err.startswith("error: ") and err.count("\n") == 1, err
    for text in expected:
        assert text in err, (text, err)


def dp_source(tmp_path, rng, zip_store=True):
    """A small Diffusion Policy replay buffer (low-dim keys only)."""
    episodes = [{"robot_eef_pose": rng.normal(size=(n, 6)), "robot_gripper_qpos": rng.uniform(0, 0.08, (n, 1)),
                 "action": rng.normal(size=(n, 6)), "timestamp": 0.1 * np.arange(n)} for n in LENGTHS]
    name = "dp.zarr.zip" if zip_store else "dp.zarr"
    return write_zarr_v2_buffer(tmp_path / name, episodes, {}, zip_store=zip_store)


def lerobot_source(tmp_path, rng):
    episodes = [{"state": rng.normal(size=(n, 7)).astype(np.float32), "action": rng.normal(size=(n, 7)).astype(np.float32),
                 "front": smooth_frames(rng, n), "wrist": smooth_frames(rng, n), "task": "pick"} for n in LENGTHS]
    return write_lerobot_v3(tmp_path / "lerobot", episodes, tasks=["pick"])


def our_source(tmp_path, rng):
    path = tmp_path / "ours.zarr"
    with ReplayBuffer.create(path) as rb:
        for n in LENGTHS:
            rb.add_episode({"camera_0": smooth_frames(rng, n), "robot_eef_pose": rng.normal(size=(n, 6)).astype(np.float32),
                            "robot_gripper_pwm": rng.uniform(1000, 2000, (n, 1)).astype(np.float32),
                            "action": rng.normal(size=(n, 7)).astype(np.float32), "timestamp": 0.1 * np.arange(n)},
                           episode_meta())
    return path


SOURCES = {"import-dp": dp_source, "import-lerobot": lerobot_source, "export-dp": our_source,
           "export-lerobot": our_source}


# ---------------------------------------------------------------- item 3: what --force may replace

@pytest.mark.parametrize("out", [".", ".."])
@pytest.mark.parametrize("command", list(SOURCES))
def test_force_never_replaces_the_current_directory_or_its_parent(tmp_path, rng, capsys, monkeypatch, command, out):
    src = SOURCES[command](tmp_path, rng)
    cwd = tmp_path / "work/sub"
    cwd.mkdir(parents=True)
    sentinels = [tmp_path / "work/keep.txt", cwd / "keep.txt"]
    for sentinel in sentinels:
        sentinel.write_text("stored")
    monkeypatch.chdir(cwd)
    code, _, err = run(capsys, command, src, out, "--force")
    assert code == 2
    one_error_line(err, f"{out}: ", "current directory")
    assert all(s.read_text() == "stored" for s in sentinels)
    assert sorted(os.listdir(cwd)) == ["keep.txt"] and sorted(os.listdir(tmp_path / "work")) == ["keep.txt", "sub"]


def test_force_never_replaces_the_source_or_a_folder_holding_it(tmp_path, rng, capsys):
    src = dp_source(tmp_path / "data", rng, zip_store=False)
    for out in (src, src.parent, tmp_path / "data/../data/dp.zarr"):
        code, _, err = run(capsys, "import-dp", src, out, "--force")
        assert code == 2
        one_error_line(err, f"{out}: ", "the source")
    buffer = our_source(tmp_path, rng)
    code, _, err = run(capsys, "export-lerobot", buffer, tmp_path, "--force")
    assert code == 2 and "the source" in err
    assert run(capsys, "import-dp", src, tmp_path / "out.zarr")[0] == 0            # both sources intact
    assert ReplayBuffer.open(buffer).n_episodes == len(LENGTHS)


def test_force_replaces_only_a_replay_buffer_or_a_lerobot_dataset(tmp_path, rng, capsys):
    src, buffer = dp_source(tmp_path, rng), our_source(tmp_path, rng)
    folder = tmp_path / "results"
    folder.mkdir()
    (folder / "notes.txt").write_text("stored")
    (tmp_path / "notes.zip").write_text("stored")
    for command, source, out in [("import-dp", src, folder), ("export-lerobot", buffer, folder),
                                 ("export-dp", buffer, tmp_path / "notes.zip")]:
        code, _, err = run(capsys, command, source, out, "--force")
        assert code == 2
        one_error_line(err, f"{out} exists and is not a replay buffer or LeRobot dataset", "--force")
    assert (folder / "notes.txt").read_text() == "stored" and (tmp_path / "notes.zip").read_text() == "stored"
    # what --force is for: replacing an earlier conversion, in every format
    for command, source, out in [("import-dp", src, tmp_path / "out.zarr"), ("export-dp", buffer, tmp_path / "x.zarr.zip"),
                                 ("export-lerobot", buffer, tmp_path / "lerobot"),
                                 ("import-lerobot", tmp_path / "lerobot", tmp_path / "out.zarr")]:
        for _ in range(2):
            code, _, err = run(capsys, command, source, out, "--force")
            assert code == 0, err


TERMINATED_IMPORT = textwrap.dedent("""
    import os, signal, sys
    from diffusion_framework.data.interop import importing

    complete, calls = importing.complete_episode, []

    def complete_then_terminate(*args, **kwargs):  # SIGTERM while the second episode is being written
        calls.append(1)
        if len(calls) == 2:
            os.kill(os.getpid(), signal.SIGTERM)
        return complete(*args, **kwargs)

    importing.complete_episode = complete_then_terminate
    from diffusion_framework.data.__main__ import main
    sys.exit(main(sys.argv[1:]))
""")


def test_sigterm_during_an_import_leaves_no_temporary_output(tmp_path, rng):
    src = dp_source(tmp_path, rng)
    result = run_subprocess("import-dp", src, tmp_path / "out.zarr", script=TERMINATED_IMPORT)
    assert result.returncode == 128 + signal.SIGTERM, (result.returncode, result.stderr)
    assert leftovers(tmp_path, "out.zarr") == []


def test_a_leftover_temporary_output_is_named_by_the_next_run(tmp_path, rng, capsys):
    src = dp_source(tmp_path, rng)
    stale = tmp_path / "out.zarr.tmp-0badc0de"   # what a SIGKILL leaves behind
    stale.mkdir()
    code, out, err = run(capsys, "import-dp", src, tmp_path / "out.zarr")
    assert code == 0, err
    assert f"note: {stale} is left from an interrupted run" in out
    assert stale.is_dir()   # named, not removed: it may be another run's, still being written


# ---------------------------------------------------------------- item 4: foreign datasets are data

def _edit_episodes(src, column, values):
    path = src / "meta/episodes/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    pq.write_table(table.set_column(table.column_names.index(column), column, [values]), path)


def _edit_info(src, **fields):
    info = json.loads((src / "meta/info.json").read_text())
    (src / "meta/info.json").write_text(json.dumps({**info, **fields}))


def test_lerobot_duplicate_episode_index_is_refused(tmp_path, rng, capsys):
    src = lerobot_source(tmp_path, rng)
    _edit_episodes(src, "episode_index", [0, 0, 2])   # row 1 would pair episode 0's state with episode 1's frames
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 2
    one_error_line(err, "meta/episodes", "episode_index 0", "2 times")
    assert leftovers(tmp_path, "out.zarr") == []


@pytest.mark.parametrize(("from_timestamps", "expected"), [
    ([0.0, -0.8, 1.6], ["episode 1", "from_timestamp -0.8", ">= 0"]),
    ([0.0, 0.4, 1.6], ["episodes 0 and 1", "share frames 4..7", "observation.images.front"]),
], ids=["negative", "overlapping"])
def test_lerobot_episode_frames_must_be_the_episodes_own(tmp_path, rng, capsys, from_timestamps, expected):
    src = lerobot_source(tmp_path, rng)
    _edit_episodes(src, "videos/observation.images.front/from_timestamp", from_timestamps)
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 2
    one_error_line(err, "meta/episodes", *expected)
    assert leftovers(tmp_path, "out.zarr") == []


@pytest.mark.parametrize(("key", "template", "expected"), [
    ("data_path", "/etc/{chunk_index}/file-{file_index:03d}.parquet", "outside the dataset"),
    ("data_path", "../{chunk_index}/file-{file_index:03d}.parquet", "outside the dataset"),
    ("data_path", "data/{chunk_index.__class__.__name__}.parquet", "unsupported field"),
    ("data_path", "data/chunk-{chunk_index:040000000000d}/file-{file_index:03d}.parquet", "unsupported field"),
    ("data_path", "data/{0}/{chunk_index}.parquet", "unsupported field"),
    ("data_path", 3, "expected a path template"),
    ("video_path", "/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4", "outside the dataset"),
    ("video_path", None, "expected a path template"),
], ids=["absolute", "parent", "attribute", "40GB-width", "positional", "not-a-string", "video-absolute", "video-none"])
def test_lerobot_path_templates_are_data_kept_inside_the_dataset(tmp_path, rng, capsys, key, template, expected):
    src = lerobot_source(tmp_path, rng)
    _edit_info(src, **{key: template})
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 2
    one_error_line(err, "meta/info.json", key, expected)
    assert leftovers(tmp_path, "out.zarr") == []


def test_lerobot_path_templates_do_not_leave_the_dataset_through_symlinks(tmp_path, rng, capsys):
    src = lerobot_source(tmp_path, rng)
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    (src / "data/chunk-000").rename(outside / "chunk-000")
    (src / "data/chunk-000").symlink_to(outside / "chunk-000", target_is_directory=True)
    code, _, err = run(capsys, "import-lerobot", src, tmp_path / "out.zarr")
    assert code == 2
    one_error_line(err, "meta/info.json", "data_path", "outside the dataset")


def test_dp_declared_shape_is_checked_against_the_stored_chunks(tmp_path, rng):
    src = dp_source(tmp_path, rng, zip_store=False)
    rows = 400_000_000   # 9 GiB and more per key, declared in a few hundred bytes of metadata
    for key in ("action", "robot_eef_pose", "robot_gripper_qpos", "timestamp"):
        path = src / f"data/{key}/.zarray"
        meta = json.loads(path.read_text())
        path.write_text(json.dumps({**meta, "shape": [rows, *meta["shape"][1:]]}))
    zarr.open_array(src / "meta/episode_ends", mode="r+", zarr_format=2)[:] = [8, 16, rows]
    result = run_subprocess("import-dp", src, tmp_path / "out.zarr", memory_gib=8)
    assert result.returncode == 2, result.stderr[-2000:]
    one_error_line(result.stderr, "data/action", f"{rows}", "chunks", "the store holds 1")
    assert leftovers(tmp_path, "out.zarr") == []


def test_dp_chunks_left_unwritten_as_fill_value_still_import(tmp_path, rng, capsys):
    src = dp_source(tmp_path, rng, zip_store=False)
    zarr.open_array(src / "data/robot_gripper_qpos", mode="r+", zarr_format=2)[:] = 0   # zarr 3 drops all-fill chunks
    assert not any(p.name[0].isdigit() for p in (src / "data/robot_gripper_qpos").iterdir())
    code, _, err = run(capsys, "import-dp", src, tmp_path / "out.zarr")
    assert code == 0, err
    assert not ReplayBuffer.open(tmp_path / "out.zarr").get_episode(0)["robot_gripper_pwm"].any()
