"""Test helpers for import/export: datasets written in other projects' own layouts, by the formats'
libraries directly (zarr v2 + imagecodecs' numcodecs codecs; pyarrow + PyAV), never by our exporters."""
from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import zarr
from imagecodecs.numcodecs import register_codecs
from zarr.storage import LocalStore, ZipStore

register_codecs(verbose=False)
IMAGE_HW = (32, 32)


def smooth_frames(rng: np.random.Generator, length: int, hw: tuple[int, int] = IMAGE_HW) -> np.ndarray:
    """Moving colour gradients (camera-like content: lossy video codecs keep them close)."""
    h, w = hw
    y, x = np.mgrid[0:h, 0:w]
    phase = rng.uniform(0, 2 * np.pi, 3)
    frames = [np.stack([127 + 100 * np.sin(x / 6 + y / 9 + t / 4 + p) for p in phase], axis=-1) for t in range(length)]
    return np.clip(np.stack(frames), 0, 255).astype(np.uint8)


def write_zarr_v2_buffer(path: Path, episodes: list[dict[str, np.ndarray]], compressors: dict[str, object],
                         zip_store: bool = True) -> Path:
    """A Diffusion Policy / UMI replay buffer as their code writes it: zarr v2, data/<key>
    concatenated over episodes (frames one per chunk), meta/episode_ends."""
    store = ZipStore(path, mode="w") if zip_store else LocalStore(path)
    root = zarr.open_group(store, mode="w", zarr_format=2)
    data = root.require_group("data")
    for key in episodes[0]:
        value = np.concatenate([ep[key] for ep in episodes])
        chunks = (1, *value.shape[1:]) if value.ndim == 4 else value.shape
        arr = data.create_array(key, shape=value.shape, dtype=value.dtype, chunks=chunks,
                                compressor=compressors.get(key, "auto"))
        arr[:] = value
    root.require_group("meta").create_array("episode_ends", data=np.cumsum([len(next(iter(ep.values()))) for ep in episodes]))
    store.close()
    return path


def write_lerobot_v3(root: Path, episodes: list[dict[str, np.ndarray]], tasks: list[str], fps: int = 10) -> Path:
    """A LeRobotDataset v3.0 directory (one file of each kind, cameras `front` and `wrist`) written with
    pyarrow and PyAV. Each episode: observation.state (T, 7), action (T, 7), front / wrist frames, task."""
    cameras = ["observation.images.front", "observation.images.wrist"]
    rows: dict[str, list] = {k: [] for k in ("observation.state", "action", "timestamp", "frame_index",
                                              "episode_index", "index", "task_index")}
    episode_rows: dict[str, list] = {k: [] for k in ("episode_index", "tasks", "length", "data/chunk_index",
                                                      "data/file_index", "dataset_from_index", "dataset_to_index")}
    start = 0
    for i, ep in enumerate(episodes):
        n = len(ep["action"])
        rows["observation.state"] += ep["state"].tolist()
        rows["action"] += ep["action"].tolist()
        rows["timestamp"] += (np.arange(n) / fps).tolist()
        rows["frame_index"] += list(range(n))
        rows["episode_index"] += [i] * n
        rows["index"] += list(range(start, start + n))
        rows["task_index"] += [tasks.index(ep["task"])] * n
        for key, value in [("episode_index", i), ("tasks", [ep["task"]]), ("length", n), ("data/chunk_index", 0),
                           ("data/file_index", 0), ("dataset_from_index", start), ("dataset_to_index", start + n)]:
            episode_rows[key].append(value)
        for cam in cameras:
            episode_rows.setdefault(f"videos/{cam}/chunk_index", []).append(0)
            episode_rows.setdefault(f"videos/{cam}/file_index", []).append(0)
            episode_rows.setdefault(f"videos/{cam}/from_timestamp", []).append(start / fps)
            episode_rows.setdefault(f"videos/{cam}/to_timestamp", []).append((start + n) / fps)
        start += n
    (root / "data/chunk-000").mkdir(parents=True)
    vec = pa.list_(pa.float32(), 7)
    types = {"observation.state": vec, "action": vec, "timestamp": pa.float32()}
    pq.write_table(pa.table({k: pa.array(v, types.get(k, pa.int64())) for k, v in rows.items()}),
                   root / "data/chunk-000/file-000.parquet")
    (root / "meta/episodes/chunk-000").mkdir(parents=True)
    pq.write_table(pa.table(episode_rows), root / "meta/episodes/chunk-000/file-000.parquet")
    pq.write_table(pa.table({"task_index": list(range(len(tasks))), "task": tasks}), root / "meta/tasks.parquet")
    h, w = episodes[0]["front"].shape[1:3]
    for cam in cameras:
        path = root / f"videos/{cam}/chunk-000/file-000.mp4"
        path.parent.mkdir(parents=True)
        with av.open(str(path), mode="w") as container:
            stream = container.add_stream("libx264", rate=fps)
            stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
            stream.time_base = Fraction(1, fps)
            stream.options = {"crf": "10"}
            frames = np.concatenate([ep[cam.rsplit(".", 1)[1]] for ep in episodes])
            for t, image in enumerate(frames):
                frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                frame.pts = t
                container.mux(stream.encode(frame))
            container.mux(stream.encode())
    video = {"dtype": "video", "shape": [h, w, 3], "names": ["height", "width", "channels"]}
    scalar = lambda dtype: {"dtype": dtype, "shape": [1], "names": None}  # noqa: E731
    info = {"codebase_version": "v3.0", "robot_type": "so100", "fps": fps, "total_episodes": len(episodes),
            "total_frames": start, "total_tasks": len(tasks), "chunks_size": 1000,
            "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
            "features": {"observation.state": {"dtype": "float32", "shape": [7], "names": None},
                         "action": {"dtype": "float32", "shape": [7], "names": None},
                         **{cam: video for cam in cameras}, "timestamp": scalar("float32"),
                         **{k: scalar("int64") for k in ("frame_index", "episode_index", "index", "task_index")}}}
    (root / "meta/info.json").write_text(json.dumps(info))
    return root


def decode_video(path: Path) -> np.ndarray:
    """Every frame of an mp4, (N, H, W, 3) uint8."""
    with av.open(str(path)) as container:
        return np.stack([f.to_ndarray(format="rgb24") for f in container.decode(video=0)])


def mean_abs_error(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(np.int16) - b.astype(np.int16)).mean())


def leftovers(directory: Path, name: str) -> list[str]:
    """Anything an interrupted conversion to `directory/name` could have left behind."""
    return sorted(p.name for p in directory.iterdir() if p.name.startswith(name))


def run(capsys, *argv) -> tuple[int, str, str]:
    """`python -m diffusion_framework.data *argv` in this process: its exit status, stdout and stderr."""
    from diffusion_framework.data.__main__ import main

    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def assert_import_dp_refuses(capsys, src: Path, out_dir: Path, expected: list[str]) -> None:
    """`import-dp src` exits 2 with one `error:` line holding each of `expected`, and leaves no output."""
    code, out, err = run(capsys, "import-dp", src, out_dir / "out.zarr")
    assert code == 2
    assert err.startswith("error: ") and err.count("\n") == 1, err
    for text in expected:
        assert text in err, (text, err)
    assert leftovers(out_dir, "out.zarr") == []


def set_feature_names(root: Path, **names: object) -> Path:
    """Rewrite the `names` of features of a LeRobot dataset's meta/info.json (a feature name's dots
    as double underscores: observation__state=[...]), as its recorder would have written them."""
    path = root / "meta/info.json"
    info = json.loads(path.read_text())
    for key, value in names.items():
        info["features"][key.replace("__", ".")]["names"] = value
    path.write_text(json.dumps(info))
    return root


def episode_stats(episodes: dict[str, list], feature: str) -> list[dict[str, np.ndarray]]:
    """Each episode's statistics of `feature` from a LeRobot episodes table (pyarrow to_pydict),
    its stats/<feature>/<stat> columns."""
    prefix = f"stats/{feature}/"
    columns = {k[len(prefix):]: v for k, v in episodes.items() if k.startswith(prefix)}
    return [{stat: np.asarray(values[i], np.float64) for stat, values in columns.items()}
            for i in range(len(episodes["episode_index"]))]


def aggregate_stats(stats: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Dataset statistics from episodes' as LeRobot's aggregate_feature_stats forms them: min of
    mins, max of maxes, count-weighted mean, pooled variance; quantiles as an envelope (lowest
    for q <= 50, highest above), an estimate, not the dataset's quantile."""
    counts = np.array([s["count"][0] for s in stats], np.float64)
    weights = counts.reshape(-1, *[1] * stats[0]["mean"].ndim) / counts.sum()
    means = np.stack([s["mean"] for s in stats])
    mean = (weights * means).sum(axis=0)
    variance = (weights * (np.stack([s["std"] for s in stats]) ** 2 + (means - mean) ** 2)).sum(axis=0)
    out = {"min": np.min([s["min"] for s in stats], axis=0), "max": np.max([s["max"] for s in stats], axis=0),
           "mean": mean, "std": np.sqrt(variance), "count": np.array([counts.sum()])}
    for key in (k for k in stats[0] if k.startswith("q")):
        pick = np.min if int(key[1:]) <= 50 else np.max
        out[key] = pick([s[key] for s in stats], axis=0)
    return out


def write_dp_video(path: Path, frames: np.ndarray, fps: int, pts: list[int] | None = None) -> Path:
    """One camera's mp4 as Diffusion Policy's VideoRecorder.create_h264 writes it (PyAV, H.264 yuv420p,
    crf 18, profile high, frame i at i / fps); `pts` (in 1 / fps) gives frames other times, e.g. gaps."""
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames.shape[1:3]
    with av.open(str(path), mode="w") as container:
        stream = container.add_stream("h264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
        stream.time_base = Fraction(1, fps)
        stream.options = {"crf": "18", "profile": "high"}
        for t, image in zip(range(len(frames)) if pts is None else pts, frames):
            frame = av.VideoFrame.from_ndarray(image, format="rgb24")
            frame.pts = t
            container.mux(stream.encode(frame))
        container.mux(stream.encode())
    return path


def write_dp_real_dataset(root: Path, episodes: list[dict[str, np.ndarray]], videos: list[dict[int, np.ndarray]],
                          fps: int = 30) -> Path:
    """A Diffusion Policy real-robot dataset (diffusion_policy/real_world/real_env.py's layout):
    root/replay_buffer.zarr with the low-dimensional `episodes` only (zarr v2 directory) and
    root/videos/<episode>/<camera index>.mp4 from `videos` (per episode: camera index -> frames at `fps`)."""
    write_zarr_v2_buffer(root / "replay_buffer.zarr", episodes, {}, zip_store=False)
    for episode, cameras in enumerate(videos):
        for camera, frames in cameras.items():
            write_dp_video(root / "videos" / str(episode) / f"{camera}.mp4", frames, fps)
    return root
