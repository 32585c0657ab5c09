"""The import/export subcommands of `python -m diffusion_framework.data`; one `add_*` per command."""
from __future__ import annotations

import argparse
from pathlib import Path

from diffusion_framework.data.codecs import IMAGE_COMPRESSORS
from diffusion_framework.data.interop import dp_zarr, lerobot_export, lerobot_import, staging
from diffusion_framework.data.interop.importing import DEFAULT_FPS, META_DEFAULTS, parse_meta_args
from diffusion_framework.data.interop.keymap import parse_map_args
from diffusion_framework.data.interop.video import PIX_FMTS

MAP_HELP = ("TARGET=SOURCE[+SOURCE...]: build our key TARGET from source keys, concatenated on the last axis; "
            "a SOURCE may be sliced: KEY[start:stop]. Replaces TARGET's defaults; TARGET= drops it. Repeatable.")
META_HELP = ("KEY=VALUE: episode metadata for every imported episode, overriding the source "
             f"(missing fields get {', '.join(f'{k}={v!r}' for k, v in META_DEFAULTS.items())}, reported). Repeatable.")
FORCE_HELP = ("replace OUT if it is a replay buffer, a LeRobot dataset or an empty directory (only once the new "
              "output is complete; never the current directory or the source)")


def _run(action, out: Path) -> int:
    """Run one conversion to `out`, printing what it reports and any temporary output an earlier,
    killed run left beside `out` (bad input: the CLI's one error line, exit 2)."""
    for line in action():
        print(line)
    for path in staging.leftovers(out):
        print(f"  note: {path} is left from an interrupted run (or is one still running); remove it then")
    return 0


def _import_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--map", action="append", default=[], metavar="TARGET=SOURCE", help=MAP_HELP)
    parser.add_argument("--meta", action="append", default=[], metavar="KEY=VALUE", help=META_HELP)
    parser.add_argument("--image-compressor", choices=IMAGE_COMPRESSORS, default="lz4",
                        help="how OUT stores frames (default lz4)")
    parser.add_argument("--force", action="store_true", help=FORCE_HELP)


def _import_dp(args: argparse.Namespace) -> int:
    return _run(lambda: dp_zarr.import_dp(
        args.src, args.out, overrides=parse_map_args(args.map), meta=parse_meta_args(args.meta), fps=args.fps,
        gripper_scale=args.gripper_scale, gripper_offset=args.gripper_offset, force=args.force,
        image_compressor=args.image_compressor, video_size=args.video_size).lines(), args.out)


def _frame_size(text: str) -> tuple[int, int]:
    """`--video-size 96x128` -> (96, 128): height x width, positive integers."""
    height, sep, width = text.lower().partition("x")
    if not (sep and height.isdecimal() and width.isdecimal() and int(height) > 0 and int(width) > 0):
        raise argparse.ArgumentTypeError(f"{text!r}: expected HEIGHTxWIDTH in pixels, e.g. 96x96")
    return int(height), int(width)


def add_import_dp(sub: argparse._SubParsersAction) -> None:
    defaults = "; ".join(f"{t} <- {' or '.join(c)}" for t, c in dp_zarr.DP_DEFAULTS.items())
    p = sub.add_parser(
        "import-dp", help="Diffusion Policy / UMI zarr v2 replay buffer -> our buffer",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Import a Diffusion Policy or UMI replay buffer (zarr v2: data/<key>, meta/episode_ends; "
                    "a .zarr.zip or a .zarr directory; JPEG 2000 / JPEG XL frames need imagecodecs), or a Diffusion "
                    "Policy real-robot dataset: a folder holding replay_buffer.zarr (low-dim data) and "
                    "videos/<episode>/<camera index>.mp4 (the folder or its replay_buffer.zarr).",
        epilog=f"default key map (first existing source wins): {defaults}.\n"
               "UMI's camera0_rgb is the gripper camera, hence our wrist camera_1.\n"
               "videos/<episode>/<i>.mp4 is the source key camera_<i>: step k gets the first frame at or after\n"
               "  k / fps s (fps: --fps, else the buffer's timestamps), cropped to --video-size's aspect and resized.\n"
               "gripper: a source without robot_gripper_pwm gets robot_gripper_pwm = scale * width_or_qpos + offset;\n"
               "  without any gripper key it is 0. action: 7 columns as is; 6 (pose) + the measured gripper;\n"
               "  absent (UMI) = the next step's pose + gripper.\n"
               "examples:\n"
               "  python -m diffusion_framework.data import-dp pusht_real data/dp.zarr --map camera_0=camera_3\n"
               "  python -m diffusion_framework.data import-dp dataset.zarr.zip data/umi.zarr --fps 60 \\\n"
               "      --gripper-scale 10000 --meta task=cup_arrangement --map camera_0=camera0_rgb --map camera_1=")
    p.add_argument("src", type=Path, help="the source .zarr.zip file, .zarr directory or real-robot dataset folder")
    p.add_argument("out", type=Path, help="the new buffer, e.g. data/imported.zarr")
    p.add_argument("--fps", type=float, default=None,
                   help=f"frame rate (default: from the source's timestamps, else {DEFAULT_FPS:g})")
    p.add_argument("--gripper-scale", type=float, default=1.0,
                   help="gripper PWM per unit of the source's gripper value (default 1)")
    p.add_argument("--gripper-offset", type=float, default=0.0, help="gripper PWM at source value 0 (default 0)")
    p.add_argument("--video-size", type=_frame_size, default=dp_zarr.DEFAULT_VIDEO_SIZE, metavar="HxW",
                   help="frames decoded from videos/: centre-cropped to this aspect and resized, as our cameras do "
                        f"(default {'x'.join(map(str, dp_zarr.DEFAULT_VIDEO_SIZE))}: task.image_size's default)")
    _import_options(p)
    p.set_defaults(run=_import_dp)


def _export_dp(args: argparse.Namespace) -> int:
    def action():
        rb = dp_zarr.export_dp(args.buffer, args.out, image_codec=args.image_codec, force=args.force)
        return [f"wrote {args.out}: {rb.n_episodes} episodes, {rb.n_steps} steps, keys {', '.join(rb.keys())}"]
    return _run(action, args.out)


def add_export_dp(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-dp", help="our buffer -> Diffusion Policy zarr v2 replay buffer (.zarr.zip)",
        description="Write a buffer as a Diffusion Policy replay buffer: a zarr v2 zip with data/<key> "
                    "(one frame per chunk) and meta/episode_ends; our episode metadata goes to meta's attributes. "
                    "Diffusion Policy / UMI load such a zip with ReplayBuffer.copy_from_store("
                    "zarr.ZipStore(path, mode='r'), store=zarr.MemoryStore()) under zarr 2, their own JPEG 2000 "
                    "codec registered (the stored codec config holds only the arguments it takes). "
                    "Example: python -m diffusion_framework.data export-dp data/x.zarr x.zarr.zip")
    p.add_argument("buffer", type=Path, help="our replay buffer (.zarr directory)")
    p.add_argument("out", type=Path, help="the zip to write, e.g. x.zarr.zip")
    p.add_argument("--image-codec", choices=("jpeg2k", "none"), default="jpeg2k",
                   help="frames as lossless JPEG 2000 (imagecodecs_jpeg2k, default) or uncompressed")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(run=_export_dp)


def _export_lerobot(args: argparse.Namespace) -> int:
    def action():
        info, skipped = lerobot_export.export_lerobot(args.buffer, args.out, vcodec=args.vcodec, crf=args.crf,
                                                      pix_fmt=args.pix_fmt, robot_type=args.robot_type,
                                                      force=args.force)
        return [f"wrote {args.out}: LeRobotDataset {info['codebase_version']}, {info['total_episodes']} episodes, "
                f"{info['total_frames']} frames at {info['fps']:g} fps, features {', '.join(info['features'])}"
                ] + ([f"  note: keys not exported: {', '.join(skipped)}"] if skipped else [])
    return _run(action, args.out)


def add_export_lerobot(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-lerobot", help="our buffer -> LeRobotDataset v3.0 directory",
        description="Write a buffer as a LeRobotDataset v3.0 (parquet + mp4, one file of each kind): "
                    "observation.state = robot_eef_pose + robot_gripper_pwm, action, observation.images.<camera>, "
                    "timestamp = frame_index / fps, absolute_timestamp = ours; episode metadata (operator, case, "
                    "camera_setup, success, start_time, arranger, extra_meta) and each episode's stats/<feature>/<stat> "
                    "as episode columns; stats.json with LeRobot's quantiles (q01 .. q99). Videos as LeRobot writes "
                    "them: AV1 (libsvtav1, crf 30) yuv420p. Frames are lossy: mean error 3.2-4.5 uint8 levels at the "
                    "defaults, 2.3-3.4 with --vcodec h264 (crf 10), 1.1-1.4 with --pix-fmt yuv444p (H.264; browsers "
                    "do not play it), measured on the simulator's 32x32 frames. "
                    "Example: python -m diffusion_framework.data export-lerobot data/x.zarr lerobot/x")
    p.add_argument("buffer", type=Path, help="our replay buffer (.zarr directory)")
    p.add_argument("out", type=Path, help="the dataset directory to write")
    codecs = "; ".join(f"{c}: {e.library}, crf {e.crf}" for c, e in lerobot_export.VIDEO_ENCODERS.items())
    p.add_argument("--vcodec", choices=sorted(lerobot_export.VIDEO_ENCODERS), default=None,
                   help=f"video codec ({codecs}); default av1 (LeRobot's) if this PyAV has libsvtav1 and the pixel "
                        "format is yuv420p, else h264")
    p.add_argument("--crf", type=int, default=None,
                   help="constant quality, lower is better and larger (default: the codec's, above)")
    p.add_argument("--pix-fmt", choices=PIX_FMTS, default=lerobot_export.DEFAULT_PIX_FMT,
                   help="yuv420p: what LeRobot writes, plays in browsers and hardware decoders, even sizes only "
                        "(default); yuv444p: full colour resolution, H.264 only")
    p.add_argument("--robot-type", default="unknown", help="info.json's robot_type (default unknown)")
    p.add_argument("--force", action="store_true", help=FORCE_HELP)
    p.set_defaults(run=_export_lerobot)


def _import_lerobot(args: argparse.Namespace) -> int:
    return _run(lambda: lerobot_import.import_lerobot(
        args.src, args.out, overrides=parse_map_args(args.map), meta=parse_meta_args(args.meta), force=args.force,
        image_compressor=args.image_compressor).lines(), args.out)


def add_import_lerobot(sub: argparse._SubParsersAction) -> None:
    defaults = "; ".join(f"{t} <- {' or '.join(c)}" for t, c in lerobot_import.LEROBOT_DEFAULTS.items())
    p = sub.add_parser(
        "import-lerobot", help="LeRobotDataset v3.0 directory -> our buffer",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Import a LeRobotDataset v3.0 directory (meta/info.json, parquet data, mp4 videos).",
        epilog="state and action by their features' names in info.json: robot_eef_pose <- observation.state's\n"
               "  x y z rx|wx ry|wy rz|wz columns, robot_gripper_pwm <- its gripper_pwm|gripper_pos|gripper column,\n"
               "  action <- action's pose and gripper columns (names also as ee.x, eef_x, gripper.pos); other names\n"
               "  (joint angles, Euler angles, deltas): the import refuses, map the columns with --map; a feature\n"
               "  of 7 columns without names is taken as ours (x y z rx ry rz gripper_pwm), reported.\n"
               f"cameras: {defaults};\n"
               "  without observation.images.camera_* features, video features in name order become\n"
               "  camera_0, camera_1, ...\n"
               "timestamp: absolute_timestamp if present, else start_time + the relative timestamp.\n"
               "examples:\n"
               "  python -m diffusion_framework.data import-lerobot lerobot/x data/x.zarr\n"
               "  python -m diffusion_framework.data import-lerobot aloha data/aloha.zarr \\\n"
               "      --map robot_eef_pose=observation.state[0:6] --map robot_gripper_pwm=observation.state[6:7] \\\n"
               "      --map action=action[0:7] \\\n"
               "      --map camera_0=observation.images.cam_high --map camera_1=observation.images.cam_left_wrist")
    p.add_argument("src", type=Path, help="the dataset directory (holding meta/info.json)")
    p.add_argument("out", type=Path, help="the new buffer, e.g. data/imported.zarr")
    _import_options(p)
    p.set_defaults(run=_import_lerobot)


def add_interop_commands(sub: argparse._SubParsersAction) -> None:
    """Register import-dp, export-dp, export-lerobot and import-lerobot."""
    for add in (add_import_dp, add_export_dp, add_export_lerobot, add_import_lerobot):
        add(sub)
