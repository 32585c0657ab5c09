"""Import and export of other projects' dataset formats (Diffusion Policy / UMI zarr, LeRobotDataset v3).

One job per module: `errors` (the one exception type), `staging` (outputs appear whole or not at
all), `keymap` (which source keys become which of our keys), `importing` (episodes into a new
ReplayBuffer, missing metadata filled and reported), `video` (mp4 frames with PyAV), `dp_zarr` and
`lerobot` with `lerobot_export` / `lerobot_import` (the formats), `cli` (their subcommands of
`python -m diffusion_framework.data`).
"""
