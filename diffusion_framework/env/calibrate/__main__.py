"""`python -m diffusion_framework.env.calibrate [out=FILE] <collect.yaml overrides>`: measure the rig's latencies
and write them (the package's docstring says how and where). An entry point: it composes collect.yaml through
the schema registry, which imports every layer."""
from __future__ import annotations

import os
import sys

from diffusion_framework.common.atomic import write_atomically
from diffusion_framework.configs import compose_config
from diffusion_framework.env.calibrate import LatencyEstimate, measure_latency, measured_latency_file
from diffusion_framework.env.factory import make_env


def main(argv: list[str] | None = None) -> LatencyEstimate:
    """Compose collect.yaml's env and task with the command line's overrides, measure, write."""
    overrides = list(sys.argv[1:] if argv is None else argv)
    out = next((o.split("=", 1)[1] for o in overrides if o.startswith("out=")), None)
    overrides = [o for o in overrides if not o.startswith("out=")]
    cfg = compose_config("collect", ["operator=calibrate", *overrides])
    with make_env(cfg.env, cfg.task) as env:
        env.home()  # hardware: where the arm is free to move; the sim has no home pose and resets
        env.reset(case=0, seed=0)
        estimate = measure_latency(env)
        out = out or (None if env.scene.simulated else measured_latency_file())
    if out:
        write_atomically(out, estimate.as_config())
    print(f"robot command latency {estimate.robot_action_s * 1e3:.1f} ms; cameras: "  # noqa: T201 - the CLI's result
          + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in estimate.camera_s.items())
          + (f"\nwritten to {os.path.normpath(out)}" if out else ""))
    return estimate


if __name__ == "__main__":
    main()
