"""`python -m diffusion_framework.studies study=<name>`: run one of conf/study/ end to end."""
import os

import hydra
from omegaconf import DictConfig, OmegaConf

from diffusion_framework.common.atomic import write_atomically
from diffusion_framework.common.paths import CONF_DIR
from diffusion_framework.configs import register_configs
from diffusion_framework.studies.runner import Runner, stage_seconds

register_configs()


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="study")
def main(cfg: DictConfig) -> None:
    study = OmegaConf.to_object(cfg.study)
    runner = Runner(str(cfg.root), study.scale, data_root=str(cfg.data_root), dry_run=bool(cfg.dry_run))
    table = study.run(runner)
    seconds = stage_seconds(runner.root)
    timing = (f"\nThis invocation: {runner.elapsed()}. Stage time over all invocations at this scale: "
              + ", ".join(f"{k} {v / 60:.1f} min" for k, v in seconds.items()) + ".\n")
    out = os.path.join(runner.root, f"{cfg.name}.md")
    if not cfg.dry_run:
        write_atomically(out, table + timing)
    print("\n" + table + timing + (f"Written to {out}." if not cfg.dry_run else "(dry run: nothing ran)"))
    if runner.failures:
        raise SystemExit(f"{len(runner.failures)} stage(s) failed; the table shows what finished. "
                         "Fix the cause (the logs above) and re-run the same command to resume.")


if __name__ == "__main__":
    main()
