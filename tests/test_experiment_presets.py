"""Experiment presets compose the way `python train.py experiment=<name>` applies them."""
from hydra import compose, initialize_config_dir

from helpers_train import CONF_DIR, compose_train


def test_cpu_demo_preset_overrides_the_training_defaults():
    default, demo = compose_train([]), compose_train(["experiment=cpu_demo"])
    assert default.training.num_epochs != demo.training.num_epochs == 12
    assert default.n_obs_steps == 2 and demo.n_obs_steps == 1
    assert demo.training.checkpoint_every == 3 and demo.optimizer.lr == 1.0e-3
    assert demo.policy.relative_position and not default.policy.relative_position
    assert demo.encoder.crop_ratio == 1.0 != default.encoder.crop_ratio
    assert demo.policy.noise_scheduler.prediction_type == "sample" != default.policy.noise_scheduler.prediction_type
    assert list(demo.denoiser.down_dims) == [64, 128, 256] and demo.encoder.feature_dim == 64
    assert demo.encoder.backbone == "resnet18" and demo.denoiser._target_.endswith("ConditionalUnet1D")
    # a command-line override still wins over the preset
    assert compose_train(["experiment=cpu_demo", "training.num_epochs=3"]).training.num_epochs == 3


def test_table1_presets_pick_their_architecture():
    expected = {"res18_unet": ("resnet18", "ConditionalUnet1D"),
                "res18_transformer": ("resnet18", "TransformerDenoiser"),
                "res34_transformer": ("resnet34", "TransformerDenoiser"),
                "fpn_transformer": ("fpn_resnet34", "TransformerDenoiser")}
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for preset, (backbone, denoiser) in expected.items():
            cfg = compose(config_name="train", overrides=[f"+experiment/table1={preset}"])
            assert cfg.encoder.backbone == backbone and cfg.denoiser._target_.endswith(denoiser), preset
