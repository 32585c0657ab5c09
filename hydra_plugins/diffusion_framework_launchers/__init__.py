"""The slurm / slurm_local launchers (conf/hydra/launcher/), where Hydra looks for plugins.

Hydra's plugin scan runs every public module of `hydra_plugins` again in each process, which makes
new classes of the ones defined there; the launchers live in a private module, which it leaves
alone, so that the launcher a job unpickles stays importable by name (submitit pickles it again to
requeue the job). Without the slurm extra (hydra-submitit-launcher) there is nothing to extend.
"""
import importlib.util

if importlib.util.find_spec("hydra_plugins.hydra_submitit_launcher") is not None:
    from hydra_plugins.diffusion_framework_launchers._launchers import LocalLauncher, SlurmLauncher  # noqa: F401
