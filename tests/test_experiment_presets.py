"""Experiment presets compose the way `python train.py experiment=<name>` applies them."""
from hydra import compose, initialize_config_dir

from diffusion_framework.common.paths import CONF_DIR
from diffusion_framework.policy.parts import make_policy
from helpers_train import compose_train


def test_cpu_demo_preset_overrides_the_training_defaults():
    default, demo = compose_train([]), compose_train(["experiment=cpu_demo"])
    assert default.training.max_steps is None and demo.training.max_steps == 2000  # a budget in steps
    assert default.n_obs_steps == 2 and demo.n_obs_steps == 1
    assert demo.training.checkpoint_every == 4 and demo.optimizer.lr == 1.0e-3
    assert (demo.encoder.pool, demo.encoder.stem_maxpool, demo.encoder.stages) == ("spatial_softmax", False, 2)
    assert (default.encoder.pool, default.encoder.stem_maxpool, default.encoder.stages) == ("avg", True, 4)
    assert demo.policy.relative_position and not default.policy.relative_position
    assert demo.encoder.crop_ratio == 1.0 != default.encoder.crop_ratio
    assert demo.policy.noise_scheduler.prediction_type == "sample" != default.policy.noise_scheduler.prediction_type
    assert list(demo.denoiser.down_dims) == [64, 128, 256] and demo.encoder.feature_dim == 64
    assert demo.encoder.backbone == "resnet18" and demo.denoiser._target_.endswith("ConditionalUnet1D")
    # a command-line override still wins over the preset
    assert compose_train(["experiment=cpu_demo", "training.max_steps=30"]).training.max_steps == 30


def test_cpu_small_is_the_demo_recipe_for_any_architecture():
    small = compose_train(["experiment=cpu_small", "encoder=fpn_resnet34", "denoiser=transformer"])
    demo = compose_train(["experiment=cpu_demo"])
    assert small.encoder.backbone == "fpn_resnet34" and small.denoiser._target_.endswith("TransformerDenoiser")
    assert (small.encoder.pool, small.encoder.stages, small.n_obs_steps) == (demo.encoder.pool, 2, 1)
    same = ("relative_position", "rotation_normalization", "noise_scheduler")
    assert all(small.policy[k] == demo.policy[k] for k in same)
    assert small.training == demo.training and small.optimizer.lr == demo.optimizer.lr


def test_cpu_long_preset_is_the_demo_recipe_on_a_five_times_longer_schedule_with_warmup():
    demo, long = compose_train(["experiment=cpu_demo"]), compose_train(["experiment=cpu_long"])
    assert long.training.max_steps == 10000 == 5 * demo.training.max_steps
    assert long.optimizer.lr_warmup_steps == 500 > demo.optimizer.lr_warmup_steps
    assert long.encoder == demo.encoder and long.denoiser == demo.denoiser and long.policy == demo.policy


def test_table1_presets_pick_their_architecture():
    expected = {"res18_unet": ("resnet18", "ConditionalUnet1D"),
                "res18_transformer": ("resnet18", "TransformerDenoiser"),
                "res34_transformer": ("resnet34", "TransformerDenoiser"),
                "fpn_transformer": ("fpn_resnet34", "TransformerDenoiser")}
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for preset, (backbone, denoiser) in expected.items():
            cfg = compose(config_name="train", overrides=[f"+experiment/table1={preset}"])
            assert cfg.encoder.backbone == backbone and cfg.denoiser._target_.endswith(denoiser), preset


def test_each_denoiser_brings_its_own_optimizer_recipe():
    unet, transformer = compose_train(["denoiser=unet"]), compose_train(["denoiser=transformer"])
    assert list(unet.optimizer.betas) == [0.95, 0.999] and list(transformer.optimizer.betas) == [0.9, 0.95]
    assert transformer.optimizer.denoiser_weight_decay == 1.0e-3 > unet.optimizer.denoiser_weight_decay
    assert transformer.optimizer.lr_warmup_steps == 1000 > unet.optimizer.lr_warmup_steps
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):  # a Table I job gets its denoiser's
        job = compose(config_name="train", overrides=["+experiment/table1=res34_transformer"])
    assert list(job.optimizer.betas) == [0.9, 0.95]
    assert compose_train(["denoiser=transformer", "optimizer.lr=3e-4"]).optimizer.lr == 3e-4


def test_parameter_groups_keep_biases_norms_and_position_embeddings_from_decay():
    
    from diffusion_framework.model.optimizer import parameter_groups

    cfg = compose_train(["denoiser=transformer", "denoiser.n_layers=1", "denoiser.width=32", "denoiser.n_heads=2",
                         "task.image_size=[16,16]"])
    model = make_policy(cfg.policy)
    encoder, decay, no_decay = parameter_groups(model, 1e-6, 1e-3)
    names = {id(p): n for n, p in model.named_parameters()}
    assert [g["weight_decay"] for g in (encoder, decay, no_decay)] == [1e-6, 1e-3, 0.0]
    assert all(names[id(p)].startswith("encoder.") for p in encoder["params"])
    assert all(p.ndim == 2 for p in decay["params"])
    skipped = {names[id(p)] for p in no_decay["params"]}
    assert {"denoiser.action_pos", "denoiser.cond_pos", "denoiser.norm.weight", "denoiser.head.bias"} <= skipped
    total = sum(len(g["params"]) for g in (encoder, decay, no_decay))
    assert total == len(list(model.parameters()))  # every parameter in exactly one group


def test_dp_reference_preset_is_diffusion_policys_real_image_recipe():
    dp = compose_train(["experiment=dp_reference"])
    encoder = (dp.encoder.backbone, dp.encoder.pool, dp.encoder.stem_maxpool, dp.encoder.stages)
    assert encoder == ("resnet18", "avg", True, 4)
    assert dp.encoder.crop_ratio == 0.9 and not dp.encoder.share_rgb_model and dp.encoder.imagenet_norm
    assert dp.encoder.feature_dim is None                      # each camera's 512 pooled features, as DP concatenates
    assert (dp.n_obs_steps, dp.horizon, dp.n_action_steps) == (2, 16, 8)
    assert dp.policy.noise_scheduler.prediction_type == "epsilon" and not dp.policy.relative_position
    assert dp.policy.num_inference_steps == 16                 # eval_real_robot.py's DDIM steps
    assert list(dp.denoiser.down_dims) == [512, 1024, 2048] and dp.denoiser._target_.endswith("ConditionalUnet1D")
    assert (dp.optimizer.lr, dp.optimizer.lr_warmup_steps, dp.training.lr_scheduler) == (1.0e-4, 500, "cosine")
    assert list(dp.optimizer.betas) == [0.95, 0.999] and dp.dataloader.batch_size == 64 and dp.ema.power == 0.75
