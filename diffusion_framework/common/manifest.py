"""`<run_dir>/manifest.json`: what a training run was, written by training before its first step;
and where a checkpoint's policy file (`policy.loading`) and run are.

Evaluation reads the run's task, architecture and demo count from the manifest, so it needs
neither the training buffers nor a checkpoint to describe the run.
"""
import json
import os
import types
import typing
from dataclasses import asdict, dataclass, fields
from typing import Any

from diffusion_framework.common.atomic import write_json_atomically

FILENAME = "manifest.json"
SCHEMA_VERSION = 1
# An architecture has one id (`res18_unet`: conf/experiment/table1/, a task's paper.vpr, run dirs, the benches)
# and one label (`Res18/UNet`: Table I's own, in reports), both from its encoder and denoiser choices.
ENCODER_IDS = {"resnet18": "res18", "resnet34": "res34", "fpn_resnet34": "fpn"}
ENCODER_LABELS = {"resnet18": "Res18", "resnet34": "Res34", "fpn_resnet34": "FPN"}
DENOISER_LABELS = {"unet": "UNet", "transformer": "TF"}
SPLIT_KEYS = ("path", "train", "val")
# fields younger than schema version 1: None when an older run's manifest lacks them
ADDED_LATER = ("arrangers", "precision")


def architecture_id(encoder: str, denoiser: str) -> str:
    """'res18_unet' style id of an architecture (conf/encoder/resnet18.yaml + conf/denoiser/unet.yaml)."""
    return f"{ENCODER_IDS.get(str(encoder), str(encoder))}_{denoiser}"


def architecture_label(encoder: str | None, denoiser: str | None) -> str:
    """'Res18/UNet' style label of Table I; unknown names are shown as they are."""
    enc = ENCODER_LABELS.get(str(encoder), str(encoder))
    den = DENOISER_LABELS.get(str(denoiser), str(denoiser))
    return f"{enc}/{den}"


class ManifestError(ValueError):
    """A manifest file that cannot be read or lacks what a run's manifest holds."""


@dataclass(frozen=True)
class RunManifest:
    """A run's data, split, normaliser and architecture.

    `encoder`/`denoiser`: the Hydra config group choices (conf/encoder/<name>.yaml). `splits`: per
    buffer, {"path", "train": episode ids, "val": episode ids}, after `filters` and `max_episodes`. `n_demos`: the
    episodes of all splits, teleoperated by `operators`, their scenes arranged by `arrangers` ("sim": the
    simulation, by seed; None: a run older than the field). `normalizer`: per key, its scale, offset and input min/max/mean/std.
    `precision`: the training step's arithmetic, "bf16" (autocast: training.amp, `auto` resolved on the
    training device) or "fp32"; None: a run older than the field.
    """

    tasks: list
    encoder: str
    denoiser: str
    architecture: str
    filters: dict | None
    max_episodes: int | None
    val_ratio: float
    splits: list
    n_demos: int
    operators: list
    normalizer: dict
    n_obs_steps: int
    horizon: int
    n_action_steps: int
    image_size: list
    seed: int
    arrangers: list | None = None
    precision: str | None = None
    schema_version: int = SCHEMA_VERSION


def policy_file_path(ckpt_path: str | os.PathLike) -> str:
    """The policy file beside a checkpoint: `epoch=0050.ckpt` -> `epoch=0050.safetensors`."""
    return os.path.splitext(os.fspath(ckpt_path))[0] + ".safetensors"


def manifest_path(run_dir: str | os.PathLike) -> str:
    return os.path.join(os.fspath(run_dir), FILENAME)


def run_dir_of(ckpt_path: str | os.PathLike) -> str:
    """The run a checkpoint belongs to: the folder holding its `checkpoints/` folder."""
    return os.path.dirname(os.path.dirname(os.path.abspath(os.fspath(ckpt_path))))


def write_manifest(run_dir: str | os.PathLike, manifest: RunManifest) -> str:
    """Write `<run_dir>/manifest.json` atomically."""
    return write_json_atomically(manifest_path(run_dir), asdict(manifest), indent=2)


def _accepted(hint: type | types.UnionType) -> tuple[type, ...]:
    """The JSON value types a field's annotation (`dict | None`, `float`) accepts."""
    accepted = typing.get_args(hint) if isinstance(hint, types.UnionType) else (hint,)
    return accepted + ((int,) if hint is float else ())


def _check(path: str, data: Any) -> None:
    """Every field present with its type, the schema version ours and each split complete: else ManifestError."""
    if not isinstance(data, dict):
        raise ManifestError(f"manifest {path!r} holds a {type(data).__name__}, expected a JSON object")
    for field in fields(RunManifest):
        if field.name not in data and field.name in ADDED_LATER:
            continue
        if field.name not in data:
            raise ManifestError(f"manifest {path!r} lacks key {field.name!r}")
        value, accepted = data[field.name], _accepted(field.type)
        if isinstance(value, bool) and bool not in accepted or not isinstance(value, accepted):
            raise ManifestError(f"manifest {path!r}: key {field.name!r} is {value!r}, expected "
                                f"{' or '.join(t.__name__ for t in accepted)}")
    if data["schema_version"] != SCHEMA_VERSION:
        raise ManifestError(f"manifest {path!r}: key 'schema_version' is {data['schema_version']}, "
                            f"this code reads version {SCHEMA_VERSION}")
    for i, split in enumerate(data["splits"]):
        if not isinstance(split, dict) or any(k not in split for k in SPLIT_KEYS):
            raise ManifestError(f"manifest {path!r}: key 'splits' entry {i} is {split!r}, expected {{{SPLIT_KEYS}}}")


def read_manifest(run_dir: str | os.PathLike) -> RunManifest:
    """`<run_dir>/manifest.json`, checked; a missing, unreadable or incomplete file is a clear error."""
    path = manifest_path(run_dir)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"manifest {path!r} does not exist: is {os.fspath(run_dir)!r} a train.py run dir? "
                                "(runs trained before manifests were written have none)")
    try:
        with open(path) as f:
            data = json.load(f)
    except (OSError, ValueError) as err:
        raise ManifestError(f"manifest {path!r} cannot be read as JSON: {err}") from err
    _check(path, data)
    return RunManifest(**{f.name: data[f.name] for f in fields(RunManifest) if f.name in data})
