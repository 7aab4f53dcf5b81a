"""The one policy interface every method implements: EndoLIFT, the paper's baselines and a
user's own policy (openpi's `BasePolicy.infer` idea, with LeRobot's per-policy input
declaration).

    chunk = policy.predict(rgb, instruction, prev_action, seed=0, proprio=None, route=None)
    chunk.motor        # [(B,) H, 3] motor units per step (a_fwd < 0 advances)

In: a tip-camera frame [H, W, 3] uint8 (or a batch [B, H, W, 3]), the instruction text
(or a list), the previous executed action [3] in motor units, and only where the policy
declares them in `inputs`: proprioception [6] (`endolift.policy.proprio`) and the route
cue [3] (`twin.route`). `seed` is one int (one noise draw for the batch) or a sequence
of one int per frame (each frame's own draw, as offline evaluation needs). Out: a
`Chunk` of H x 3 actions.

`endolift.policies.load_policy(spec)` turns what a user types after `--policy` into a
policy; `examples/route_follower.py` is a documented user policy."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence, runtime_checkable

import numpy as np

from endolift.errors import PolicyError


@dataclass
class Chunk:
    normalized: np.ndarray     # [(B,) H, 3] in [-1, 1] scale units
    motor: np.ndarray          # [(B,) H, 3] motor units


@dataclass(frozen=True)
class PolicyInputs:
    """What a policy reads besides the frame, the instruction and the previous action."""

    proprio: bool = False          # [6] depth and bend, achieved and commanded
    route: bool = False            # [3] the route cue
    # how it reads the instruction: "text" its words; "mode" only the axial mode of a canonical
    # string (ModeFlag's literal bit); "none" not at all (DINOv2 + MLP). N/A in the language
    # figures unless "text", in the instruction swap too for "none"
    instruction: str = "text"
    image_size: int = 64           # px: frames are area-resized to this square before predict
    horizon: int = 32              # H, actions per chunk
    action_scale: tuple[float, float, float] = (60.0, 150.0, 150.0)   # motor units of normalized 1

    def __post_init__(self):
        if self.instruction not in ("text", "mode", "none"):
            raise PolicyError(f"PolicyInputs.instruction must be text, mode or none, got {self.instruction!r}")


@runtime_checkable
class ActionPolicy(Protocol):
    inputs: PolicyInputs

    def predict(self, rgb, instruction, prev_action, seed: int | Sequence[int] = 0, proprio=None,
                route=None) -> Chunk: ...


def check_policy(policy, spec: str = "the policy"):
    if not isinstance(policy, ActionPolicy) or not isinstance(getattr(policy, "inputs", None), PolicyInputs):
        raise PolicyError(f"{spec} does not implement the policy interface (an `inputs: PolicyInputs` "
                          f"attribute and predict(rgb, instruction, prev_action, seed, proprio, route) -> Chunk)")
    return policy


def frame_batch(rgb, image_size: int) -> np.ndarray:
    """[B, S, S, 3] uint8 from a frame or a batch of them, resized like the training frames."""
    from twin.policy_frame import policy_frame

    arr = np.asarray(rgb)
    if arr.ndim == 3:
        arr = arr[None]
    if arr.ndim != 4 or arr.shape[-1] != 3 or arr.dtype != np.uint8:
        raise PolicyError(f"images must be [H, W, 3] or [B, H, W, 3] uint8, got {arr.shape} {arr.dtype}")
    if arr.shape[1:3] != (image_size, image_size):
        arr = np.stack([policy_frame(a, image_size) for a in arr])
    return arr


def batch_texts(instruction, b: int) -> list[str]:
    texts = [instruction] * b if isinstance(instruction, str) else list(instruction)
    if len(texts) != b:
        raise PolicyError(f"batch sizes differ: {b} images, {len(texts)} instructions")
    return texts


def broadcast_rows(x, b: int, dim: int, what: str) -> np.ndarray:
    """[B, dim] float32 from one row or B rows."""
    arr = np.asarray(x, dtype=np.float64).reshape(-1, dim)
    if arr.shape[0] not in (1, b):
        raise PolicyError(f"batch sizes differ: {b} images, {arr.shape[0]} {what}")
    return np.ascontiguousarray(np.broadcast_to(arr, (b, dim)))


def seeds_for(seed, b: int) -> list[int] | None:
    """None for one draw for the batch, else one int per frame."""
    if np.ndim(seed) == 0:
        return None
    seeds = [int(s) for s in seed]
    if len(seeds) != b:
        raise PolicyError(f"batch sizes differ: {b} images, {len(seeds)} seeds")
    return seeds


def as_chunk(norm: np.ndarray, scale, single: bool) -> Chunk:
    norm = np.clip(np.asarray(norm, dtype=np.float64), -1.0, 1.0)
    motor = norm * np.asarray(scale, dtype=np.float64)
    return Chunk(norm[0] if single else norm, motor[0] if single else motor)
