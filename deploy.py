"""Run a chosen policy on the arm, episode after episode: `python deploy.py env=sim run_dir=outputs/<run>`."""
import hydra
from omegaconf import DictConfig

from diffusion_framework.configs import register_configs, validate
from diffusion_framework.eval.deploy import deploy

register_configs()  # the typed schemas conf/ builds on


@hydra.main(version_base="1.3", config_path="conf", config_name="deploy")
def main(cfg: DictConfig) -> None:
    deploy(validate(cfg))  # values out of range are refused before the arm moves


if __name__ == "__main__":
    main()
