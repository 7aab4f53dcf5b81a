"""Dot products and lengths over the last axis that give the same bits on every CPU.

numpy's `np.dot`, `@` and the vector `np.linalg.norm` go through BLAS, whose kernels
OpenBLAS picks by CPU at load time and whose roundings differ between them: the same lung
seed built another collision mesh with the AVX-512 (SkylakeX) kernels than with the AVX2
ones, so its recorded sessions could not be replayed exactly there. Products summed by
numpy's own elementwise loops round the same everywhere."""

from __future__ import annotations

import numpy as np


def dot(a, b) -> np.ndarray:
    """sum(a * b) over the last axis (broadcast)."""
    return np.add.reduce(np.asarray(a, dtype=np.float64) * np.asarray(b, dtype=np.float64), axis=-1)


def norm(v) -> np.ndarray:
    """Euclidean length over the last axis."""
    return np.sqrt(dot(v, v))
