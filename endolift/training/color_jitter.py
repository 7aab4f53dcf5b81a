"""Colour jitter (`train --color-jitter`): each training frame seen under another light
and tissue colour.

Why: the policy is trained on colon frames only, and the organs it must also drive
look different. The twin's stomach is redder and darker than its colon, its lumen a
soft dark centre among folds rather than a sharp hole; the lung is paler and greyer.
What carries the steering in all three is where the frame is darkest, not its hue or
exposure. A probe on the demonstrator's bend (`scripts/probe_color_jitter.py`: a small
CNN trained on colon frames, tested on the demonstrator's own frames in the unseen
organs) gave sign accuracy 0.50 -> 0.72 in the stomach with this jitter, the lung and a
held-out colon unchanged (0.76, 0.81); in closed loop it did not help (docs/experiments.md).

Each draw is a gamma, a white balance (one gain per channel), a contrast and a
brightness factor, each log-uniform within its range, applied in that order to the
frame in [0, 1]. The draw is a function of (seed, sample, step), so a resumed run sees
the same frames. Targets, state and instruction are untouched."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch.utils.data import Dataset

from endolift.training.data import StepView, sample_at


@dataclass(frozen=True)
class ColorJitterConfig:
    """Half-widths of each factor's range in natural-log units: a factor is exp(U(-w, w))."""
    gamma: float = 0.4              # pixel ** gamma: 0.67x .. 1.49x (shadow depth)
    white_balance: float = 0.25     # per-channel gain: 0.78x .. 1.28x (tissue colour, light temperature)
    contrast: float = 0.4           # about the frame's mean: 0.67x .. 1.49x
    brightness: float = 0.5         # 0.61x .. 1.65x (light power, distance to the wall)


def jitter_image(image: torch.Tensor, rng: np.random.Generator, cfg: ColorJitterConfig) -> torch.Tensor:
    """[3, S, S] uint8 -> the same frame under one random draw, uint8."""
    gamma, r, g, b, contrast, brightness = np.exp(rng.uniform(-1.0, 1.0, 6) * np.array(
        [cfg.gamma, cfg.white_balance, cfg.white_balance, cfg.white_balance, cfg.contrast, cfg.brightness]))
    x = (image.float() / 255.0).clamp_min(1e-4) ** float(gamma)
    x = x * torch.tensor([r, g, b], dtype=x.dtype)[:, None, None]
    mean = x.mean()
    x = ((x - mean) * float(contrast) + mean) * float(brightness)
    return (x.clamp(0.0, 1.0) * 255.0).round().to(torch.uint8)


class ColorJitterView(StepView):
    """A training set whose frames are colour-jittered at random, per (sample, step)."""

    def __init__(self, base: Dataset, seed: int, cfg: ColorJitterConfig | None = None):
        super().__init__(base)
        self.seed, self.cfg = seed, cfg or ColorJitterConfig()

    def sample(self, i: int, step: int) -> dict:
        s = dict(sample_at(self.base, i, step))
        s["image"] = jitter_image(s["image"], np.random.default_rng([self.seed, i, step, 2]), self.cfg)
        return s
