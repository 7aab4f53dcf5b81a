"""Lumen phantoms: colon and its dilated variant colon-wide (seen domain), lung and stomach
(unseen), or a user's mesh."""

import importlib

from twin.phantoms.model import Branch, Phantom, Region

# built on first use: a process that only unpickles a Phantom (the render process) does
# not pay for open3d's import (about 0.5 s of CPU)
_LAZY = {"LumenFiles": "twin.phantoms.custom", "load_custom": "twin.phantoms.custom",
         "NAMES": "twin.phantoms.registry", "build_phantom": "twin.phantoms.registry"}

__all__ = ["Branch", "Phantom", "Region", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'twin.phantoms' has no attribute {name!r}")
