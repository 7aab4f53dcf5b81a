"""The paper's episode-level split: 90/5/5 train/valid/test with seed 42. Episodes, never
frames, are assigned, so no episode is shared across splits."""

from __future__ import annotations

import math

import numpy as np

SPLITS = ("train", "valid", "test")


def split_sizes(n: int, fractions=(0.9, 0.05, 0.05)) -> tuple[int, int, int]:
    """Floors for train and valid, the rest to test: 185 episodes -> 166/9/10, the
    paper's counts. From three episodes on, valid and test get at least one each;
    fewer all go to train."""
    if n < 3:
        return n, 0, 0
    n_train, n_valid = math.floor(fractions[0] * n), math.floor(fractions[1] * n)
    n_valid = max(n_valid, 1)
    n_train = min(n_train, n - n_valid - 1)
    return n_train, n_valid, n - n_train - n_valid


def split_names(names: list[str], seed: int = 42, fractions=(0.9, 0.05, 0.05)) -> dict[str, list[str]]:
    """Episode names -> {"train": [...], "valid": [...], "test": [...]}. Depends only on the
    set of names (sorted first), so every tool computes the same split."""
    order = sorted(set(names))
    perm = np.random.default_rng(seed).permutation(len(order))
    n_train, n_valid, _ = split_sizes(len(order), fractions)
    picked = [order[i] for i in perm]
    parts = (picked[:n_train], picked[n_train:n_train + n_valid], picked[n_train + n_valid:])
    return {s: sorted(p) for s, p in zip(SPLITS, parts)}
