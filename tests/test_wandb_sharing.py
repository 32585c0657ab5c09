"""Results shared on wandb, offline (no login): a multirun's training runs share a group and carry
task/encoder/denoiser tags; an evaluation joins its training run's group with the VPR table, the
VPR-vs-epoch plot, trial videos and the best policy as a model artifact. Read back from the offline
run's files and its `.wandb` log, without a server."""
from __future__ import annotations

import csv
import json
import os
import struct
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.hydra_config import HydraConfig

from diffusion_framework.common.logging import RUN_INFO, read_run_info
from diffusion_framework.common.paths import CONF_DIR
from diffusion_framework.eval.wandb_report import EvalLoggingConfig, artifact_name
from helpers_eval import eval_overrides
from helpers_train import make_buffer, tiny_overrides, train_workspace

BLOCK = 32768  # the .wandb log is a leveldb-style record log: 7-byte file header, 32 KiB blocks
FULL, FIRST, MIDDLE, LAST = 1, 2, 3, 4


def wandb_records(run_dir: str | os.PathLike, timeout_s: float = 60.0) -> list:
    """The records (wandb_internal_pb2.Record) of the one offline wandb run under `run_dir`/wandb, once
    its log is complete (`run.finish()` can return before wandb's service has written the last block)."""
    [log] = Path(run_dir).glob("wandb/offline-run-*/run-*.wandb")
    deadline = time.monotonic() + timeout_s
    while not (records := parse_log(log.read_bytes())) or records[-1].WhichOneof("record_type") != "exit":
        assert time.monotonic() < deadline, f"{log}: no exit record after {timeout_s} s"
        time.sleep(0.2)
    return records


def parse_log(raw: bytes) -> list:
    """The complete records of a `.wandb` log (none while its header is not written yet)."""
    from wandb.proto import wandb_internal_pb2

    if raw[:4] != b":W&B":
        return []
    records, pos, pending = [], 7, b""
    while pos + 7 <= len(raw):
        if BLOCK - pos % BLOCK < 7:  # a block's tail too short for a header is padding
            pos += BLOCK - pos % BLOCK
            continue
        _, length, kind = struct.unpack("<IHB", raw[pos:pos + 7])
        if pos + 7 + length > len(raw):  # a record still being written
            break
        pending += raw[pos + 7:pos + 7 + length]
        pos += 7 + length
        if kind in (FULL, LAST):
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            records.append(record)
            pending = b""
        elif kind not in (FIRST, MIDDLE):
            break
    return records


def of_kind(records: list, kind: str) -> list:
    return [getattr(r, kind) for r in records if r.WhichOneof("record_type") == kind]


def run_config(run_record) -> dict:
    return {item.key: json.loads(item.value_json) for item in run_record.config.update}


@pytest.fixture
def multirun(tmp_path):
    """Hydra as in `train.py -m ...` (a multirun sweeping into tmp_path/sweep), undone afterwards."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("train", overrides=["hydra.mode=MULTIRUN", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
                      return_hydra_config=True)
    HydraConfig.instance().set_config(cfg)
    yield str(tmp_path / "sweep")
    HydraConfig.instance().cfg = None


@pytest.fixture
def offline_wandb(tmp_path, monkeypatch):
    for name, value in {"WANDB_MODE": "offline", "WANDB_SILENT": "true", "WANDB_DIR": str(tmp_path),
                        "WANDB_DATA_DIR": str(tmp_path / "wandb_data"),
                        "WANDB_CACHE_DIR": str(tmp_path / "wandb_cache")}.items():
        monkeypatch.setenv(name, value)


def test_eval_logging_config_is_checked():
    assert EvalLoggingConfig().mode == "offline"
    with pytest.raises(ValueError, match=r"logging.mode='cloud'; expected one of \('offline', 'online', 'disabled'\)"):
        EvalLoggingConfig(mode="cloud")
    with pytest.raises(ValueError, match="logging.max_videos must be >= 0, got -1"):
        EvalLoggingConfig(max_videos=-1)
    assert artifact_name("pick_place/resnet18-unet/2026-01-02_03-04-05") == \
        "policy-pick_place-resnet18-unet-2026-01-02_03-04-05"


def test_only_a_multirun_groups_its_runs(tmp_path):
    from workspaces.train_diffusion_workspace import sweep_group

    assert sweep_group() is None  # outside Hydra (tests, notebooks)
    for mode, expected in (("RUN", None), ("MULTIRUN", str(tmp_path))):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose("train", overrides=[f"hydra.mode={mode}", f"hydra.sweep.dir={tmp_path}"],
                          return_hydra_config=True)
        HydraConfig.instance().set_config(cfg)
        try:
            assert sweep_group() == expected, mode
        finally:
            HydraConfig.instance().cfg = None


def test_a_sweeps_training_run_and_its_evaluation_share_a_group_offline(tmp_path, multirun, offline_wandb):
    from diffusion_framework.eval.evaluate import evaluate

    # Training, as one job of a multirun: group = the sweep dir, tags, job_type "train".
    buffer = make_buffer(tmp_path / "synthetic.zarr", n_episodes=4, length=16)
    overrides = [o for o in tiny_overrides([buffer]) if not o.startswith("logging.mode")]
    run_dir = str(tmp_path / "run")
    train_workspace(overrides + ["training.checkpoint_every=1", "logging.mode=offline",
                                 "logging.name=sweep_job_0"], run_dir).run()
    [train_run] = of_kind(wandb_records(run_dir), "run")
    tags = ["task:pick_place", "encoder:resnet18", "denoiser:unet"]
    assert (train_run.run_group, list(train_run.tags), train_run.job_type) == (multirun, tags, "train")
    assert train_run.display_name == "sweep_job_0"
    info = read_run_info(run_dir)
    assert info == {"project": "diffusion_framework", "name": "sweep_job_0", "id": train_run.run_id,
                    "group": multirun, "job_type": "train"}
    HydraConfig.instance().cfg = None  # the evaluation is a command of its own

    # Its evaluation: same group, job_type "eval", the training run named in its config.
    eval_dir = str(tmp_path / "eval")
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose("eval_real", overrides=eval_overrides(run_dir, eval_dir, cases="[0]", n_trials=1, **{
            "logging.mode": "offline", "logging.max_videos": 3}))
    summary = evaluate(cfg)
    records = wandb_records(eval_dir)
    [eval_run] = of_kind(records, "run")
    assert (eval_run.run_group, list(eval_run.tags), eval_run.job_type) == (multirun, tags, "eval")
    assert eval_run.display_name == "eval/sweep_job_0"
    config = run_config(eval_run)
    assert config["training_run"] == "sweep_job_0" and config["training_run_id"] == train_run.run_id
    assert read_run_info(eval_dir)["job_type"] == "eval" and os.path.isfile(os.path.join(run_dir, RUN_INFO))

    # The media under files/media: the VPR table as vpr.csv has it, the plot, 3 of the 4 trial videos.
    [files] = Path(eval_dir).glob("wandb/offline-run-*/files")
    [table_file] = (files / "media" / "table").glob("vpr_*.table.json")
    table = json.loads(table_file.read_text())
    vpr_csv = list(csv.reader(open(os.path.join(eval_dir, "vpr.csv"))))
    assert table["columns"] == vpr_csv[0] and len(table["data"]) == len(vpr_csv) - 1 == 4  # 2 ckpts x (case 0, all)
    checkpoint_column = vpr_csv[0].index("checkpoint")
    assert [row[checkpoint_column] for row in table["data"]] == [row[checkpoint_column] for row in vpr_csv[1:]]
    [plot] = (files / "media" / "images").glob("vpr_vs_epoch_*.png")
    assert plot.stat().st_size == os.path.getsize(os.path.join(eval_dir, "vpr_vs_epoch.png"))
    videos = sorted((files / "media" / "videos").glob("**/*.mp4"))
    assert len(videos) == 3 == len(list(Path(eval_dir).glob("trials/**/*.mp4"))) - 1
    best = summary["best"]["checkpoint"]
    assert sum(best in str(v) for v in videos) == 2  # the best checkpoint's two camera videos first
    sizes = {p.stat().st_size for p in Path(eval_dir).glob("trials/**/*.mp4")}
    assert all(v.stat().st_size in sizes for v in videos)  # the mp4s as they are, not re-encoded

    # The best policy as a model artifact: its policy file and the run's manifest, staged offline.
    [artifact] = [a for a in of_kind(records, "artifact") if a.type == "model"]
    assert artifact.name == "policy-sweep_job_0"
    staged = {entry.path: entry.local_path for entry in artifact.manifest.contents}
    assert sorted(staged) == ["best.safetensors", "manifest.json"]
    assert all(p.startswith(str(tmp_path)) for p in staged.values())  # WANDB_DATA_DIR, not the home dir
    assert Path(staged["best.safetensors"]).read_bytes() == Path(eval_dir, "best.safetensors").read_bytes()
    assert json.loads(Path(staged["manifest.json"]).read_text())["encoder"] == "resnet18"
    assert json.loads(artifact.metadata)["checkpoint"] == best
