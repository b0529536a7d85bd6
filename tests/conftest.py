from __future__ import annotations

import copy
import importlib.util
import sys
import tomllib
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
sys.path.insert(0, str(Path(__file__).parent))  # continuous_reference


def benchmark_module(name: str) -> ModuleType:
    """The module of ``benchmarks/<name>.py`` (a folder of scripts, not a package), loaded from its file."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    if spec is None or spec.loader is None:
        raise ImportError(f"benchmarks/{name}.py cannot be loaded")
    module = importlib.util.module_from_spec(spec)
    folder = str(ROOT / "benchmarks")
    if folder not in sys.path:  # as when it runs as a script: it imports the scripts beside it
        sys.path.append(folder)
    # registered before it runs, as importlib's own recipe does: dataclasses look their module up there
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    return module


def config_dict(name: str) -> dict[str, Any]:
    """A shipped config as a TOML-shaped dict (a fresh copy)."""
    with open(CONFIGS / f"{name}.toml", "rb") as stream:
        return copy.deepcopy(tomllib.load(stream))


def diverging_config_dict() -> dict[str, Any]:
    """Example 2 as printed with every edge weight 12: c - d = -11.7, so the state overflows within a minute of
    its 120 s (a fresh copy)."""
    data = config_dict("paper_example2")
    data["run"]["duration"] = 120.0
    for edge in data["edges"]:
        edge["weight"] = 12.0
    return data


@pytest.fixture
def example2() -> dict[str, Any]:
    return config_dict("paper_example2")
