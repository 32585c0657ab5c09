"""Sweep a run's checkpoints and score them by VPR: `python eval_real.py env=sim run_dir=outputs/<run>`."""
import hydra
from omegaconf import DictConfig

from diffusion_framework.eval.evaluate import evaluate
from diffusion_framework.configs import register_configs, validate

register_configs()  # the typed schemas conf/ builds on


@hydra.main(version_base="1.3", config_path="conf", config_name="eval_real")
def main(cfg: DictConfig) -> None:
    validate(cfg)  # values out of range are refused before anything is written
    evaluate(cfg)


if __name__ == "__main__":
    main()
