"""Mirror augmentation (`train --mirror`): each training sample, with probability 1/2
per axis, seen in a mirror.

The tip camera's image axes are the bending axes (`twin.scope`: a_ud > 0 bends the tip
up in the image, a_lr > 0 right). Reflecting the world across the camera's vertical
plane maps a rotation about the image's vertical axis to its inverse and leaves the
other one alone, so a frame flipped left-right is exactly the view of the mirrored
lumen, from a tip whose left/right bend is negated, where the demonstrator bends
left/right the other way; up/down likewise. The flipped sample negates every
left/right (or up/down) quantity of the state and of the target chunk.

Why: the colon phantoms share one layout, so the direction of each turn is readable
from the insertion depth and the bend so far; a policy that learned that steers by
memory and turns the wrong way where another organ turns the other way (the twin's
stomach turns right past the cardia, where the colon's sigmoid turns left). With
mirrored samples only the view tells which way the lumen goes. The draw is a
function of (seed, sample, step), so a resumed run sees the same flips."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from endolift.policy.proprio import LR_INDICES, UD_INDICES
from endolift.training.data import StepView, sample_at

UD, LR = 1, 2                   # action axes (a_fwd, a_ud, a_lr)


def mirror_sample(sample: dict, left_right: bool, up_down: bool) -> dict:
    """The sample seen in a mirror: image [3, S, S] flipped, signs of the state [3 (+6)]
    and the target chunk [H, 3] negated along the mirrored axes."""
    if not (left_right or up_down):
        return sample
    s = dict(sample)
    proprio = s["state"].shape[-1] > 3
    state, actions, dims = s["state"].clone(), s["actions"].clone(), []
    for flip, axis, image_dim, proprio_idx in ((up_down, UD, -2, UD_INDICES), (left_right, LR, -1, LR_INDICES)):
        if flip:
            dims.append(image_dim)
            actions[..., axis] *= -1
            state[..., axis] *= -1               # the previous action
            if proprio:
                for k in proprio_idx:
                    state[..., 3 + k] *= -1
    s["image"] = torch.flip(s["image"], dims)
    s["state"], s["actions"] = state, actions
    return s


class MirrorView(StepView):
    """A training set whose samples are mirrored at random, per (sample, step)."""

    def __init__(self, base: Dataset, seed: int):
        super().__init__(base)
        self.seed = seed

    def sample(self, i: int, step: int) -> dict:
        s = sample_at(self.base, i, step)
        left_right, up_down = np.random.default_rng([self.seed, i, step, 1]).random(2) < 0.5
        return mirror_sample(s, bool(left_right), bool(up_down))
