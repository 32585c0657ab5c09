"""Where the repository's own files are: its root (where the entry points run) and conf/ (the Hydra configs).

The bottom of the layers, so any layer may find conf/ without importing the schema registry
(`diffusion_framework.configs`), which imports every layer.
"""
from __future__ import annotations

import os

REPO_ROOT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
CONF_DIR = os.path.join(REPO_ROOT, "conf")
