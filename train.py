"""Train a diffusion policy: `python train.py task=pick_place encoder=fpn_resnet34 denoiser=transformer`."""
import hydra
from omegaconf import DictConfig

from diffusion_framework.configs import register_configs, validate

register_configs()  # the typed schemas conf/ builds on


@hydra.main(version_base="1.3", config_path="conf", config_name="train")
def main(cfg: DictConfig) -> None:
    validate(cfg)  # values out of range are refused before anything is written
    hydra.utils.get_class(cfg._target_)(cfg).run()


if __name__ == "__main__":
    main()
