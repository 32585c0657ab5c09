"""Where the repository's own files are: its root (where the entry points run), conf/ (the Hydra configs) and the
lab directory (a lab's own files: calibrations, searched after conf/).

The bottom of the layers, so any layer may find conf/ without importing the schema registry
(`diffusion_framework.configs`), which imports every layer.
"""
from __future__ import annotations

import os

REPO_ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
CONF_DIR = os.path.join(REPO_ROOT, "conf")
LAB_ENV = "DIFFUSION_FRAMEWORK_LAB"


def lab_dir() -> str:
    """The lab's own config files (calibrations), searched after conf/: `$DIFFUSION_FRAMEWORK_LAB`, else lab/."""
    return os.path.abspath(os.environ.get(LAB_ENV) or os.path.join(REPO_ROOT, "lab"))
