"""Versions of FEARL and the solver libraries, recorded in every result."""

from __future__ import annotations

import platform
from functools import lru_cache
from importlib import metadata

_PACKAGES = ("fearl", "numpy", "scipy", "highspy", "z3-solver", "onnx", "onnxruntime")


@lru_cache(maxsize=1)
def versions() -> dict[str, str]:
    """Installed versions (without importing the packages)."""
    out = {"python": platform.python_version()}
    for name in _PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out
