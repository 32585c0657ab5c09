"""The optional extras' imports: one message, one exception class, one install command."""
from __future__ import annotations

import json
import pickle
import sys

import pytest

from diffusion_framework.common.optional import MissingExtraError, optional, require


def test_an_installed_module_is_returned():
    assert require("json", "dev", "the tests") is json
    assert optional("json") is json


def test_a_missing_module_names_the_feature_the_package_and_the_extra(monkeypatch):
    for name in ("pyarrow", "pyarrow.parquet"):  # import -> ImportError, even where an earlier test imported them
        monkeypatch.setitem(sys.modules, name, None)
    with pytest.raises(MissingExtraError) as err:
        require("pyarrow.parquet", "lerobot", "LeRobot datasets")
    assert str(err.value) == "LeRobot datasets needs pyarrow: pip install -e '.[lerobot]'"
    assert isinstance(err.value, ImportError) and err.value.name == "pyarrow"
    assert str(pickle.loads(pickle.dumps(err.value))) == str(err.value)  # crosses process boundaries intact
    assert optional("pyarrow.parquet") is None
