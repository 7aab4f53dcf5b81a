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

from endolift.policy.proprio import LR_INDICES, PROPRIO_DIM, UD_INDICES
from endolift.training.data import StepView, sample_at
from twin.route import ROUTE_DIM, ROUTE_LR_INDEX, ROUTE_UD_INDEX

UD, LR = 1, 2                   # action axes (a_fwd, a_ud, a_lr)


def mirror_sample(sample: dict, left_right: bool, up_down: bool) -> dict:
    """The sample seen in a mirror: image [3, S, S] flipped, signs of the state [3 (+6) (+3)]
    and the target chunk [H, 3] negated along the mirrored axes."""
    if not (left_right or up_down):
        return sample
    s = dict(sample)
    state, actions, dims = s["state"].clone(), s["actions"].clone(), []
    for flip, axis, image_dim, idx in ((up_down, UD, -2, state_indices(state.shape[-1], "ud")),
                                       (left_right, LR, -1, state_indices(state.shape[-1], "lr"))):
        if flip:
            dims.append(image_dim)
            actions[..., axis] *= -1
            state[..., idx] *= -1
    s["image"] = torch.flip(s["image"], dims)
    s["state"], s["actions"] = state, actions
    return s


def state_indices(state_dim: int, axis: str) -> list[int]:
    """The state entries that change sign with an up/down ("ud") or left/right ("lr")
    mirror: the previous action's, the proprioception's (if the state has it) and the
    route cue's (the camera frame's y or x; if the state has it, always last)."""
    idx = [UD if axis == "ud" else LR]
    if state_dim in (3 + PROPRIO_DIM, 3 + PROPRIO_DIM + ROUTE_DIM):
        idx += [3 + k for k in (UD_INDICES if axis == "ud" else LR_INDICES)]
    if state_dim in (3 + ROUTE_DIM, 3 + PROPRIO_DIM + ROUTE_DIM):
        idx.append(state_dim - ROUTE_DIM + (ROUTE_UD_INDEX if axis == "ud" else ROUTE_LR_INDEX))
    return idx


class MirrorView(StepView):
    """A training set whose samples are mirrored at random, per (sample, step)."""

    def __init__(self, base: Dataset, seed: int):
        super().__init__(base)
        self.seed = seed

    def sample(self, i: int, step: int) -> dict:
        s = sample_at(self.base, i, step)
        left_right, up_down = np.random.default_rng([self.seed, i, step, 1]).random(2) < 0.5
        return mirror_sample(s, bool(left_right), bool(up_down))
