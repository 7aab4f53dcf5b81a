"""The DINOv2 visual representation of the paper's no-language baseline: transformers'
`Dinov2Model`, at a size that trains on a CPU from random init (a stand-in with DINOv2's
design, not its self-supervised pretrained features), or real weights from a local
folder (`weights`, never downloaded). The feature is the final CLS token."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn

from endolift.errors import PolicyError

IMAGENET_MEAN = (0.485, 0.456, 0.406)       # DINOv2's normalization
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclass(frozen=True)
class DinoConfig:
    weights: str | None = None      # a local folder of Dinov2Model weights; None: random init from the sizes
    image_size: int = 64            # px, square
    patch_size: int = 8             # -> (64 / 8)^2 = 64 patch tokens and the CLS token
    width: int = 128
    layers: int = 4
    heads: int = 4


class DinoEncoder(nn.Module):
    def __init__(self, cfg: DinoConfig, model):
        super().__init__()
        self.cfg, self.model = cfg, model
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @classmethod
    def build(cls, cfg: DinoConfig) -> "DinoEncoder":
        from transformers import Dinov2Config, Dinov2Model

        if cfg.weights is not None:
            if not Path(cfg.weights).is_dir():
                raise PolicyError(f"DINOv2 weights folder {cfg.weights} does not exist")
            return cls(cfg, Dinov2Model.from_pretrained(cfg.weights, local_files_only=True))
        config = Dinov2Config(image_size=cfg.image_size, patch_size=cfg.patch_size, hidden_size=cfg.width,
                              num_hidden_layers=cfg.layers, num_attention_heads=cfg.heads, mlp_ratio=4)
        return cls(cfg, Dinov2Model(config))

    @property
    def width(self) -> int:
        return self.model.config.hidden_size

    def forward(self, images: torch.Tensor, instructions: list[str]):
        """images uint8 [B, 3, S, S]; the instruction is not read (no language interface).
        Returns the patch tokens with CLS first [B, 1 + N, D] and an all-True mask."""
        x = (images.float() / 255.0 - self.mean) / self.std
        tokens = self.model(pixel_values=x).last_hidden_state
        return tokens, torch.ones(tokens.shape[:2], dtype=torch.bool, device=tokens.device)

    def pooled(self, tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return tokens[:, 0]                 # the CLS token after the final layer norm (Dinov2Model's pooler)
