"""The lab directory on Hydra's config search path, after conf/: a lab's own files, which the configs load.

`python -m diffusion_framework.env.calibrate` and the Quest calibration write into it (lab/env/latency/
measured.yaml, lab/teleop/quest_calibration/RIG.yaml), never into the tracked conf/. It is `lab/` in the
repository (ignored by git) or the folder `DIFFUSION_FRAMEWORK_LAB` names (diffusion_framework.common.paths).
"""
from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

from diffusion_framework.common.paths import lab_dir


class LabSearchPath(SearchPathPlugin):
    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider="diffusion_framework-lab", path=f"file://{lab_dir()}")
