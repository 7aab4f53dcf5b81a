"""`Policy`: a trained EndoLIFT for inference.

    policy = Policy.load("endolift/checkpoints/endolift-cpu-dagger")      # or Policy.shipped()
    policy = Policy.shipped(realtime=True)     # its distilled student: a chunk within a control step
    chunk = policy.predict(rgb, "urgent retraction", prev_action, seed=0)
    chunk.motor        # [32, 3] motor units per step (a_fwd < 0 advances)
    chunk.normalized   # [32, 3] in [-1, 1] scale units

Batched: pass lists (or [B, H, W, 3]) and get [B, 32, 3]. Deterministic for a seed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from endolift.policy.checkpoint import load_policy_model
from endolift.errors import PolicyError
from endolift.policy.interface import (Chunk, PolicyInputs, as_chunk, batch_texts, broadcast_rows, frame_batch,
                                       seeds_for)
from endolift.policy.proprio import PROPRIO_DIM
from teleop.instructions import mode_of
from twin.mode import Mode
from twin.route import ROUTE_DIM

SHIPPED = Path(__file__).resolve().parents[1] / "checkpoints" / "endolift-cpu-dagger"
# the shipped policy's expert distilled to a smaller one (`endolift-twin distill`, its model card):
# what the real-time loops (hand-off demo, teleop autopilot) plan with by default
REALTIME = SHIPPED.with_name("endolift-cpu-distilled")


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
        self.spec: str | None = None        # the same as text: what a worker process loads it from

    @classmethod
    def load(cls, path: str | Path, variant: str | None = None) -> "Policy":
        """`variant`: refuse a checkpoint of another variant (endolift, no-vtl, modeflag)."""
        if not Path(path).exists():
            raise PolicyError(f"checkpoint {path} does not exist")
        model, meta = load_policy_model(path)
        if variant is not None and model.cfg.variant != variant:
            raise PolicyError(f"checkpoint {path} is a {model.cfg.variant!r} policy, expected {variant!r}")
        policy = cls(model, meta)
        policy.path, policy.spec = Path(path), str(path)
        return policy

    @classmethod
    def shipped(cls, variant: str | None = None, realtime: bool = False) -> "Policy":
        """The shipped policy, or with `realtime` its distilled student (`REALTIME`)."""
        folder = REALTIME if realtime else SHIPPED
        if not folder.is_dir():
            raise PolicyError(f"the shipped checkpoint is missing from {folder}; reinstall endolift-twin")
        return cls.load(folder, variant)

    @property
    def name(self) -> str:
        return {"endolift": "EndoLIFT", "no-vtl": "no-VTL", "modeflag": "ModeFlag-LCRF"}[self.cfg.variant]

    @property
    def inputs(self) -> PolicyInputs:
        c = self.cfg
        return PolicyInputs(proprio=c.proprio, route=c.route, instruction="mode" if c.variant == "modeflag" else "text",
                            image_size=c.backbone.image_size, horizon=c.expert.horizon,
                            action_scale=tuple(c.action_scale))

    def predict(self, rgb, instruction, prev_action, seed=0, mode_bit=None, proprio=None, route=None) -> Chunk:
        """rgb [H, W, 3] (any size; resized like the training frames) or a batch of them;
        instruction a string or list; prev_action [3] (or [B, 3]) executed motor units;
        proprio [6] (or [B, 6]) from `endolift.policy.proprio.proprio_vector` and route [3]
        (or [B, 3]) from `twin.route.route_cue`, for a policy trained with them; seed one
        int, or one per frame (each frame's draw as `EndoLIFT.frame_noise`)."""
        arr = frame_batch(rgb, self.cfg.backbone.image_size)
        images = torch.from_numpy(np.ascontiguousarray(arr.transpose(0, 3, 1, 2)))
        b = images.shape[0]
        texts = batch_texts(instruction, b)
        parts = [np.clip(broadcast_rows(prev_action, b, 3, "actions") / self.scale, -1, 1)]
        for used, value, dim, name, how in ((self.cfg.proprio, proprio, PROPRIO_DIM, "proprioception",
                                             "proprio=proprio_vector(...)"),
                                            (self.cfg.route, route, ROUTE_DIM, "the route cue", "route=route_cue(...)")):
            if used:
                if value is None:
                    raise PolicyError(f"this policy was trained with {name}: pass {how}")
                parts.append(broadcast_rows(value, b, dim, how.split("=")[0]))
        state = torch.from_numpy(np.concatenate(parts, axis=1).astype(np.float32))
        if mode_bit is None and self.cfg.variant == "modeflag":     # ModeFlag sees the mode as its bit, no text
            mode_bit = [int(mode_of(t) == Mode.RETRACT) for t in texts]
            texts = [""] * b
        bits = None
        if mode_bit is not None:
            bits = torch.as_tensor(np.broadcast_to(np.asarray(mode_bit), (b,)).copy(), dtype=torch.long)
        per_frame = seeds_for(seed, b)
        if per_frame is None:
            norm = self.model.sample_actions(images, texts, state, bits, torch.Generator().manual_seed(int(seed)))
        else:
            norm = self.model.sample_actions(images, texts, state, bits, noise=self.model.frames_noise(per_frame))
        return as_chunk(norm.numpy(), self.scale, np.asarray(rgb).ndim == 3)
