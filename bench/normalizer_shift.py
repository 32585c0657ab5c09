"""How far `training.init_from` moves a pretrained policy's normaliser, and what keeping it instead would cut off.

    python bench/normalizer_shift.py --pretrained data/study_cpu/basketball_100demos.zarr \
        --finetune data/study_cpu/basketball_100demos.zarr data/study_cpu/block_pick_330demos.zarr

The normaliser is fitted as train.py fits it (experiment=cpu_demo: `limits` mode, training windows with
padding) once on the pretraining buffers (P: what the pretrained weights were trained with) and once on the
fine-tuning buffers (R: what init_from refits today). One JSON line per low-dim key and the action:

- `scale_ratio` (R / P per dimension) and `offset_shift` (where P's -1..1 lands under R, its centre's move, in
  normalised units): how much the inputs and targets the pretrained weights see change under a refit;
- `outside_P`: the share of the fine-tuning data's values that P maps outside [-1, 1], per dimension and in all.
  The sampler clips its prediction to [-1, 1] (clip_sample), so with P kept these actions could not be produced.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402
import torch  # noqa: E402

from diffusion_framework.configs import compose_with_choices  # noqa: E402
from workspaces.train_diffusion_workspace import TrainDiffusionWorkspace  # noqa: E402


def fitted(paths: list[str], task: str, overrides: list[str], folder: str):
    """(the normaliser train.py fits on `paths`, the policy, the training windows in the learning space)."""
    cfg, choices = compose_with_choices("train", [
        f"task={task}", "task.image_size=[32,32]", "training.dataset_paths=[" + ",".join(paths) + "]",
        "training.device=cpu", "logging.mode=disabled", "dataloader.num_workers=0", *overrides])
    ws = TrainDiffusionWorkspace(cfg, output_dir=folder, choices=choices)
    ws.setup()
    windows = ws.train_set.low_dim_windows()
    model = ws.model
    tensors = {k: torch.as_tensor(v) for k, v in windows.items()}
    tensors["action"] = model._actions_to_frame(tensors["action"], tensors)
    learning = {k: model._to_learning(k, v.reshape(-1, v.shape[-1])) for k, v in tensors.items()}
    return model.normalizer, learning


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--pretrained", nargs="+", required=True, help="the pretraining run's buffers")
    parser.add_argument("--pretrained-task", default="basketball")
    parser.add_argument("--finetune", nargs="+", required=True, help="the fine-tuning run's buffers")
    parser.add_argument("--finetune-task", default="block_pick")
    parser.add_argument("--overrides", nargs="*", default=["experiment=cpu_demo"])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as folder:
        kept, _ = fitted(args.pretrained, args.pretrained_task, args.overrides, os.path.join(folder, "p"))
        refit, data = fitted(args.finetune, args.finetune_task, args.overrides, os.path.join(folder, "r"))
    for key in refit.keys():
        p, r = kept[key], refit[key]
        sp, op, sr, or_ = (t.detach().double().numpy() for t in (p.scale, p.offset, r.scale, r.offset))
        ratio = sr / sp
        shift = or_ - ratio * op  # P's normalised 0 (its centre) under R
        norm_p = (data[key].double().numpy() * sp + op)
        outside = (np.abs(norm_p) > 1.0 + 1e-6)
        passed = np.isclose(sp, 1) & np.isclose(op, 0) & np.isclose(sr, 1) & np.isclose(or_, 0)  # left as they are
        print(json.dumps({"bench": "normalizer_shift", "key": key, "pretrained": args.pretrained,
                          "finetune": args.finetune, "windows_rows": int(norm_p.shape[0]),
                          "scale_ratio": np.round(ratio, 3).tolist(), "offset_shift": np.round(shift, 3).tolist(),
                          "outside_P_per_dim": np.round(outside.mean(0), 4).tolist(),
                          "outside_P_any_dim": round(float(outside.any(1).mean()), 4),
                          "max_abs_under_P": np.round(np.abs(norm_p).max(0), 3).tolist(),
                          "passed_through_dims": np.flatnonzero(passed).tolist()}))


if __name__ == "__main__":
    main()
