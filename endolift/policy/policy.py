"""`Policy`: a trained EndoLIFT for inference.

    policy = Policy.load("endolift/checkpoints/endolift-cpu-dagger")      # or Policy.shipped()
    policy = Policy.shipped(realtime=True)     # its distilled student: a chunk within a control step
    chunk = policy.predict(rgb, "urgent retraction", prev_action, seed=0)
    chunk.motor        # [32, 3] motor units per step (a_fwd < 0 advances)
    chunk.normalized   # [32, 3] in [-1, 1] scale units

Batched: pass lists (or [B, H, W, 3]) and get [B, 32, 3]. Deterministic for a seed."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from endolift.policy.checkpoint import load_policy_model
from endolift.errors import PolicyError
from teleop.instructions import mode_of
from twin.mode import Mode
from twin.policy_frame import policy_frame

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "endolift-cpu-dagger"
# the shipped policy's expert distilled to a smaller one (`endolift-twin distill`, its model card):
# what the real-time loops (hand-off demo, teleop autopilot) plan with by default
REALTIME = SHIPPED.with_name("endolift-cpu-distilled")


@dataclass
class Chunk:
    normalized: np.ndarray     # [(B,) H, 3]
    motor: np.ndarray          # [(B,) H, 3] motor units


class Policy:
    def __init__(self, model, metadata: dict | None = None):
        self.model = model.eval()
        # inference only: fold the LoRA adapters into their base weights (one matmul per
        # projection instead of three; the same prefix to float rounding)
        vlm = self.model.backbone.vlm
        if not any(getattr(m, "merged", False) for m in vlm.modules()):     # one model, several Policy objects
            vlm.merge_adapter()
        self.cfg = model.cfg
        self.metadata = metadata or {}
        self.scale = np.asarray(self.cfg.action_scale, dtype=np.float64)
        self.path: Path | None = None       # the folder it was loaded from

    @classmethod
    def load(cls, path: str | Path, variant: str | None = None) -> "Policy":
        """`variant`: refuse a checkpoint of another variant (endolift, no-vtl, modeflag)."""
        if not Path(path).exists():
            raise PolicyError(f"checkpoint {path} does not exist")
        model, meta = load_policy_model(path)
        if variant is not None and model.cfg.variant != variant:
            raise PolicyError(f"checkpoint {path} is a {model.cfg.variant!r} policy, expected {variant!r}")
        policy = cls(model, meta)
        policy.path = Path(path)
        return policy

    @classmethod
    def shipped(cls, variant: str | None = None, realtime: bool = False) -> "Policy":
        """The shipped policy, or with `realtime` its distilled student (`REALTIME`)."""
        folder = REALTIME if realtime else SHIPPED
        if not folder.is_dir():
            raise PolicyError(f"the shipped checkpoint is missing from {folder}; reinstall endolift-twin")
        return cls.load(folder, variant)

    def _images(self, rgb) -> torch.Tensor:
        arr = np.asarray(rgb)
        if arr.ndim == 3:
            arr = arr[None]
        if arr.ndim != 4 or arr.shape[-1] != 3 or arr.dtype != np.uint8:
            raise PolicyError(f"images must be [H, W, 3] or [B, H, W, 3] uint8, got {arr.shape} {arr.dtype}")
        s = self.cfg.backbone.image_size
        if arr.shape[1:3] != (s, s):
            arr = np.stack([policy_frame(a, s) for a in arr])
        return torch.from_numpy(np.ascontiguousarray(arr.transpose(0, 3, 1, 2)))

    def predict(self, rgb, instruction, prev_action, seed: int = 0, mode_bit=None, proprio=None,
                route=None) -> Chunk:
        """rgb [H, W, 3] (any size; resized like the training frames) or a batch of them;
        instruction a string or list; prev_action [3] (or [B, 3]) executed motor units;
        proprio [6] (or [B, 6]) from `endolift.policy.proprio.proprio_vector` and route [3]
        (or [B, 3]) from `twin.route.route_cue`, for a policy trained with them."""
        images = self._images(rgb)
        b = images.shape[0]
        texts = [instruction] * b if isinstance(instruction, str) else list(instruction)
        prev = np.asarray(prev_action, dtype=np.float64).reshape(-1, 3)
        if len(texts) != b or prev.shape[0] not in (1, b):
            raise PolicyError(f"batch sizes differ: {b} images, {len(texts)} instructions, {prev.shape[0]} actions")
        state = np.clip(np.broadcast_to(prev / self.scale, (b, 3)), -1, 1).astype(np.float32)
        if self.cfg.proprio:
            if proprio is None:
                raise PolicyError("this policy was trained with proprioception: pass proprio=proprio_vector(...)")
            state = np.concatenate([state, np.broadcast_to(np.asarray(proprio, np.float32).reshape(-1, 6),
                                                           (b, 6))], axis=1)
        if self.cfg.route:
            if route is None:
                raise PolicyError("this policy was trained with the route cue: pass route=route_cue(...)")
            state = np.concatenate([state, np.broadcast_to(np.asarray(route, np.float32).reshape(-1, 3),
                                                           (b, 3))], axis=1)
        state = torch.from_numpy(np.ascontiguousarray(state))
        if mode_bit is None and self.cfg.variant == "modeflag":     # ModeFlag sees the mode as its bit, no text
            mode_bit = [int(mode_of(t) == Mode.RETRACT) for t in texts]
            texts = [""] * b
        bits = None
        if mode_bit is not None:
            bits = torch.as_tensor(np.broadcast_to(np.asarray(mode_bit), (b,)).copy(), dtype=torch.long)
        gen = torch.Generator().manual_seed(int(seed))
        norm = self.model.sample_actions(images, texts, state, bits, gen).numpy().astype(np.float64)
        norm = np.clip(norm, -1.0, 1.0)
        single = np.asarray(rgb).ndim == 3
        motor = norm * self.scale
        return Chunk(norm[0] if single else norm, motor[0] if single else motor)
