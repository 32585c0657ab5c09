"""DataLoader throughput of EpisodeDataset: from disk and from memory, 0 and 2 workers.

Buffer: 100 episodes x 300 steps, two 96x96 cameras; horizon 16, n_obs_steps 2, batch 64.
Modes, side by side in one run:
  memory        EpisodeDataset(in_memory=True): the whole buffer in RAM (numpy)
  disk          EpisodeDataset(in_memory=False): images read per window from chunk files
                (codecs.ChunkReader, one file per frame), low-dim keys in RAM
  disk_zarr     the same windows read through zarr slicing (one zarr call per camera per
                window): what a plain zarr 3 implementation gets
  memory_uint8  memory, with images handed over as uint8 (image_dtype="uint8"): the float
                conversion moves to the consumer (GPU), 4x fewer bytes through the queues
Target: >= 2,000 samples/s with 2 workers. Prints one JSON object per line.

    .venv/bin/python bench/dataloader.py [--seconds 4] [--layouts lz4-1,lz4-4,zstd-1]

Layouts <compressor>-<frames per chunk> are compared by size, write speed, in-memory load
time and disk-mode throughput; the "codec" lines compare the image compressors (JPEG-XL and
JPEG 2000 lossless included) on one episode.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch
import zarr
from tqdm.auto import tqdm

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from diffusion_framework.data.codecs import image_codec_available  # noqa: E402
from diffusion_framework.data.contract import ACTION_DIM, CAMERA_KEYS, GLOBAL_CAMERA, POSE_DIM, WRIST_CAMERA  # noqa: E402
from diffusion_framework.data.dataset import EpisodeDataset  # noqa: E402
from diffusion_framework.data.obs import raw_obs_to_policy_obs  # noqa: E402
from diffusion_framework.data.replay_buffer import ReplayBuffer, is_image_key  # noqa: E402
from diffusion_framework.data.sampler import SequenceSampler  # noqa: E402

SHAPE_META = {
    "obs": {GLOBAL_CAMERA: {"type": "rgb"}, WRIST_CAMERA: {"type": "rgb"},
            "state": {"type": "low_dim", "keys": ["robot_eef_pose", "robot_gripper_pwm"], "shape": [ACTION_DIM]}},
    "action": {"shape": [ACTION_DIM]},
}
N_EPISODES, N_STEPS, IMAGE = 100, 300, (96, 96)
HORIZON, N_OBS, N_ACT, BATCH = 16, 2, 8, 64


def emit(**record) -> None:
    print(json.dumps(record), flush=True)


def synthetic_frames(rng: np.random.Generator, n: int, hue: int) -> np.ndarray:
    """Camera-like frames: a smooth background, a moving block, sensor noise (compresses like video)."""
    h, w = IMAGE
    yy, xx = np.mgrid[0:h, 0:w]
    base = np.stack([(xx * 2 + hue) % 256, (yy * 2) % 256, np.full_like(xx, 90 + hue % 100)], -1).astype(np.int16)
    frames = np.repeat(base[None], n, axis=0)
    pos = (np.cumsum(rng.normal(0, 1.5, size=(n, 2)), axis=0) + [h / 2, w / 2]).astype(int) % (h - 16)
    for t, (y, x) in enumerate(pos):
        frames[t, y:y + 16, x:x + 16] = (200, 40, 40)
    frames += rng.integers(-3, 4, size=frames.shape, dtype=np.int16)
    return np.clip(frames, 0, 255).astype(np.uint8)


def build_buffer(path: Path, compressor: str, chunk_frames: int) -> dict:
    if path.exists():
        try:
            rb = ReplayBuffer.open(path)
            if rb.n_episodes == N_EPISODES:
                return {"built": False}
        except Exception:  # noqa: BLE001 - rebuild anything unusable
            pass
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    with ReplayBuffer.create(path, image_compressor=compressor, image_chunk_frames=chunk_frames, overwrite=True) as rb:
        for ep in tqdm(range(N_EPISODES), desc=f"building {path.name}", file=sys.stderr):
            pose = np.cumsum(rng.normal(0, 0.01, size=(N_STEPS, POSE_DIM)), axis=0).astype(np.float32)
            rb.add_episode({
                "timestamp": 0.1 * np.arange(N_STEPS, dtype=np.float64),
                "robot_eef_pose": pose,
                "robot_gripper_pwm": rng.uniform(0, 255, size=(N_STEPS, 1)).astype(np.float32),
                "action": np.concatenate([pose, rng.uniform(0, 255, size=(N_STEPS, 1))], 1).astype(np.float32),
                GLOBAL_CAMERA: synthetic_frames(rng, N_STEPS, 20),
                WRIST_CAMERA: synthetic_frames(rng, N_STEPS, 140),
            }, dict(operator="bench", task="bench", case=ep % 10, camera_setup="default",
                    start_time=float(ep), fps=10.0, success=True))
    return {"built": True, "write_s": time.perf_counter() - t0}


class ZarrWindowReader:
    """Reads each window of an image key with one zarr 3 slicing call (the plain approach)."""

    def __init__(self, arr) -> None:
        self.arr = arr

    def take(self, rows: np.ndarray) -> np.ndarray:
        rows = np.atleast_2d(rows)
        windows = [self.arr[int(r[0]):int(r[-1]) + 1][r - r[0]] for r in rows]
        return np.stack(windows)


class ZarrSlicingDataset(torch.utils.data.Dataset):
    """Baseline: the same windows with every image window read by one zarr 3 slicing call."""

    def __init__(self, path: Path) -> None:
        rb = ReplayBuffer.open(path)
        mem = rb.to_memory([k for k in rb.keys() if not is_image_key(k)])
        self.sampler = SequenceSampler(rb.episode_ends, HORIZON, N_OBS, N_ACT)
        root = zarr.open_group(str(path), mode="r")
        self.readers = {k: (ZarrWindowReader(root[f"data/{k}"]), N_OBS) for k in CAMERA_KEYS}
        self.readers.update({k: (mem.reader(k), N_OBS) for k in ("robot_eef_pose", "robot_gripper_pwm")})
        self.readers["action"] = (mem.reader("action"), None)

    def __len__(self) -> int:
        return len(self.sampler)

    def __getitem__(self, i: int) -> dict:
        raw = {k: v[0] for k, v in self.sampler.sample([i], self.readers).items()}
        obs = raw_obs_to_policy_obs(raw, SHAPE_META)
        return {"obs": {k: torch.from_numpy(v) for k, v in obs.items()}, "action": torch.from_numpy(raw["action"])}


def _seed_worker(worker_id: int) -> None:
    torch.set_num_threads(1)


def samples_per_second(dataset: torch.utils.data.Dataset, workers: int, seconds: float) -> tuple[float, int]:
    loader = torch.utils.data.DataLoader(dataset, batch_size=BATCH, shuffle=True, num_workers=workers,
                                         worker_init_fn=_seed_worker if workers else None,
                                         generator=torch.Generator().manual_seed(0), drop_last=True)
    it = iter(loader)
    for _ in range(max(2, workers * 2)):  # warm-up: worker start and first prefetch
        next(it)
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        try:
            batch = next(it)
        except StopIteration:
            it = iter(loader)
            continue
        n += batch["action"].shape[0]
    rate = n / (time.perf_counter() - t0)
    del it
    return rate, n


def window_read_ms(path: Path, n: int = 300) -> dict:
    """Microbenchmark: one camera's 2-frame window, zarr slicing vs direct chunk reads."""
    rb = ReplayBuffer.open(path)
    arr, direct = zarr.open_group(str(path), mode="r")[f"data/{GLOBAL_CAMERA}"], rb.reader(GLOBAL_CAMERA).read
    starts = np.random.default_rng(0).integers(0, rb.n_steps - 2, n)
    out = {}
    for name, read in (("zarr", lambda a: arr[a:a + 2]), ("direct", lambda a: direct(a, a + 2))):
        t0 = time.perf_counter()
        for a in starts:
            read(int(a))
        out[name] = 1e3 * (time.perf_counter() - t0) / n
    return out


def codec_figures(root: Path, n_frames: int = 300) -> None:
    """Per image compressor: size ratio, write and read cost per frame (one 300-step episode)."""
    rng = np.random.default_rng(1)
    frames = synthetic_frames(rng, n_frames, 20)
    episode = {"timestamp": 0.1 * np.arange(n_frames), "action": np.zeros((n_frames, ACTION_DIM), np.float32),
               GLOBAL_CAMERA: frames}
    meta = dict(operator="bench", task="bench", case=0, camera_setup="default", start_time=0.0, fps=10.0,
                success=True)
    for compressor in ("lz4", "zstd", "jpegxl", "jpeg2k"):
        if compressor in ("jpegxl", "jpeg2k") and not image_codec_available(compressor):
            emit(figure="codec", compressor=compressor, skipped="codec not available")
            continue
        path = root / f"codec_{compressor}.zarr"
        t0 = time.perf_counter()
        with ReplayBuffer.create(path, image_compressor=compressor, overwrite=True) as rb:
            rb.add_episode(episode, meta)
        write = time.perf_counter() - t0
        reader = ReplayBuffer.open(path).reader(GLOBAL_CAMERA)
        t0 = time.perf_counter()
        got = np.concatenate([reader.read(i, i + 1) for i in range(n_frames)])
        read = time.perf_counter() - t0
        assert np.array_equal(got, frames), f"{compressor} is not lossless"
        stored = sum(f.stat().st_size for f in (path / "data" / GLOBAL_CAMERA).rglob("*") if f.is_file())
        emit(figure="codec", compressor=compressor, compression_ratio=round(frames.nbytes / stored, 2),
             write_ms_per_frame=round(1e3 * write / n_frames, 3), read_ms_per_frame=round(1e3 * read / n_frames, 3))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--root", type=Path, default=Path("outputs/bench"))
    parser.add_argument("--seconds", type=float, default=4.0, help="measuring time per mode")
    parser.add_argument("--layouts", default="lz4-1,lz4-4,zstd-1", help="comma list of <compressor>-<frames per chunk>")
    parser.add_argument("--workers", default="0,2")
    args = parser.parse_args()
    torch.set_num_threads(1)
    args.root.mkdir(parents=True, exist_ok=True)
    workers = [int(w) for w in args.workers.split(",")]
    emit(figure="setup", episodes=N_EPISODES, steps=N_STEPS, image=list(IMAGE), horizon=HORIZON,
         n_obs_steps=N_OBS, batch=BATCH, cpus=os.cpu_count(), load_avg_1m=os.getloadavg()[0])
    codec_figures(args.root)
    rates: dict[str, float] = {}
    for layout in args.layouts.split(","):
        compressor, frames = layout.rsplit("-", 1)
        if compressor in ("jpegxl", "jpeg2k") and not image_codec_available(compressor):
            emit(figure="layout", layout=layout, skipped="codec not available")
            continue
        path = args.root / f"dataloader_{layout}.zarr"
        built = build_buffer(path, compressor, int(frames))
        size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
        emit(figure="layout", layout=layout, size_on_disk_mb=round(size / 2**20, 1),
             raw_mb=round(N_EPISODES * N_STEPS * 2 * IMAGE[0] * IMAGE[1] * 3 / 2**20, 1),
             **({"write_episodes_per_s": round(N_EPISODES / built["write_s"], 2)} if built["built"] else {}),
             window_read_ms={k: round(v, 4) for k, v in window_read_ms(path).items()})
        t0 = time.perf_counter()
        memory = EpisodeDataset(path, SHAPE_META, HORIZON, N_OBS, N_ACT, in_memory=True)
        emit(figure="memory_load", layout=layout, load_s=round(time.perf_counter() - t0, 2),
             ram_mb=round(memory.buffers[0].nbytes / 2**20, 1))
        datasets = {"disk": EpisodeDataset(path, SHAPE_META, HORIZON, N_OBS, N_ACT, in_memory=False)}
        if layout == args.layouts.split(",")[0]:  # the read mode does not depend on the disk layout
            datasets["memory"] = memory
            datasets["memory_uint8"] = EpisodeDataset(memory.buffers[0], SHAPE_META, HORIZON, N_OBS, N_ACT,
                                                      image_dtype="uint8")
            datasets["disk_zarr"] = ZarrSlicingDataset(path)
        del memory
        for mode, ds in datasets.items():
            for w in workers:
                rate, n = samples_per_second(ds, w, args.seconds)
                rates[f"{layout}/{mode}/w{w}"] = rate
                emit(figure="throughput", layout=layout, mode=mode, workers=w, samples_per_s=round(rate, 1),
                     samples=n, meets_2000=bool(rate >= 2000) if w == 2 else None)
    first = args.layouts.split(",")[0]
    ratio = lambda a, b: round(rates[a] / rates[b], 2) if a in rates and b in rates else None  # noqa: E731
    emit(figure="ratios", layout=first,
         disk_vs_disk_zarr_w2=ratio(f"{first}/disk/w2", f"{first}/disk_zarr/w2"),
         memory_vs_disk_w2=ratio(f"{first}/memory/w2", f"{first}/disk/w2"),
         memory_uint8_vs_memory_w2=ratio(f"{first}/memory_uint8/w2", f"{first}/memory/w2"),
         disk_w2_vs_w0=ratio(f"{first}/disk/w2", f"{first}/disk/w0"),
         memory_w2_vs_w0=ratio(f"{first}/memory/w2", f"{first}/memory/w0"),
         load_avg_1m=os.getloadavg()[0])


if __name__ == "__main__":
    main()
