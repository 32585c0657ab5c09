"""Collect demonstrations: python collect.py env=sim task=pick_place teleop=scripted operator=alice n_episodes=100"""
import hydra

from diffusion_framework.env.collection import run_collect
from diffusion_framework.configs import register_configs, validate

register_configs()  # the typed schemas conf/ builds on


@hydra.main(version_base="1.3", config_path="conf", config_name="collect")
def main(cfg) -> None:
    validate(cfg)  # values out of range are refused before anything is written
    run_collect(cfg)


if __name__ == "__main__":
    main()
