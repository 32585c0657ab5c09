"""Config nodes as plain Python values, for code that takes either."""
from __future__ import annotations

from typing import Any

from omegaconf import OmegaConf


def plain(node: Any) -> Any:
    """An OmegaConf node as plain dicts and lists (interpolations resolved); anything else as it is."""
    return OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
