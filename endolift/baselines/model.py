"""A baseline policy network: a visual or vision-language encoder and an action head,
on the paper's inputs (frame, instruction, previous action).

    dino-mlp     DINOv2 CLS feature + previous action -> MLP regression (no language)
    qwen-mlp     Qwen3-VL tokens, masked mean + previous action -> MLP regression
    qwen-groot   Qwen3-VL tokens -> GR00T-style DiT flow head (cross-attention to them)"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field

import torch
from torch import nn

from endolift.baselines.dino import DinoConfig, DinoEncoder
from endolift.baselines.heads import FlowHead, HeadConfig, MLPHead
from endolift.errors import PolicyConfigError
from twin.config import from_locked_dict

METHODS = {"dino-mlp": ("dino", "mlp"), "qwen-mlp": ("qwen", "mlp"), "qwen-groot": ("qwen", "flow")}
LABELS = {"dino-mlp": "DINOv2 + MLP", "qwen-mlp": "Qwen3-VL + MLP", "qwen-groot": "Qwen3-VL + GR00T"}


def _qwen_config_class():
    from endolift.baselines.qwen_vl import QwenVLConfig

    return QwenVLConfig


@dataclass(frozen=True)
class BaselineConfig:
    method: str = "dino-mlp"
    dino: DinoConfig = DinoConfig()
    qwen: dict = field(default_factory=dict)          # QwenVLConfig fields (its defaults where absent)
    head: HeadConfig = HeadConfig()
    action_scale: tuple[float, float, float] = (60.0, 150.0, 150.0)

    def __post_init__(self):
        if self.method not in METHODS:
            raise PolicyConfigError(f"unknown baseline {self.method!r}; choose from {', '.join(METHODS)}")
        if self.head.kind != METHODS[self.method][1]:
            raise PolicyConfigError(f"{self.method} has a {METHODS[self.method][1]} head, not {self.head.kind}")

    @property
    def encoder(self) -> str:
        return METHODS[self.method][0]

    @property
    def image_size(self) -> int:
        return self.dino.image_size if self.encoder == "dino" else self.qwen_config().image_size

    @property
    def pretrained(self) -> str | None:
        """The local folder of real encoder weights, if any (then only trained weights are saved)."""
        return self.dino.weights if self.encoder == "dino" else self.qwen.get("weights")

    def qwen_config(self):
        return _qwen_config_class()(**self.qwen)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict) -> "BaselineConfig":
        return from_locked_dict(cls, d)


def baseline_config(method: str, image_size: int = 64, patch_size: int = 8, weights: str | None = None,
                    horizon: int = 32) -> BaselineConfig:
    """The CPU size of each method, at the policy's frame size."""
    kind = METHODS.get(method, (None, "mlp"))[1]
    head = HeadConfig(kind=kind, width=256 if kind == "mlp" else 128, depth=3 if kind == "mlp" else 4,
                      horizon=horizon)
    if method == "dino-mlp":
        return BaselineConfig(method, dino=DinoConfig(weights, image_size, patch_size), head=head)
    return BaselineConfig(method, qwen={"weights": weights, "image_size": image_size, "patch_size": patch_size},
                          head=head)


class BaselineModel(nn.Module):
    def __init__(self, cfg: BaselineConfig, tokenizer=None):
        super().__init__()
        self.cfg = cfg
        if cfg.encoder == "dino":
            self.encoder = DinoEncoder.build(cfg.dino)
        else:
            from endolift.baselines.qwen_vl import QwenVLPrefix

            self.encoder = QwenVLPrefix.build(cfg.qwen_config(), tokenizer=tokenizer)
        w = self.encoder.width
        self.head = MLPHead(cfg.head, w) if cfg.head.kind == "mlp" else FlowHead(cfg.head, w)

    def _encode(self, images, instructions):
        tokens, mask = self.encoder(images, instructions)
        if self.cfg.head.kind == "mlp":
            return (self.encoder.pooled(tokens, mask),), {}
        return (tokens,), {"context_pad": ~mask}

    def compute_loss(self, batch: dict, generator: torch.Generator | None = None) -> torch.Tensor:
        args, kw = self._encode(batch["image"], batch["instruction"])
        return self.head.loss(*args, batch["state"], batch["actions"], batch["action_mask"], generator, **kw)

    @torch.no_grad()
    def sample_actions(self, images, instructions, state, x1: torch.Tensor | None = None) -> torch.Tensor:
        """[B, H, 3] normalized; x1 the flow head's starting noise (ignored by the MLP head)."""
        args, kw = self._encode(images, instructions)
        if self.cfg.head.kind == "mlp":
            return self.head.sample(*args, state)
        return self.head.sample(*args, state, x1, **kw)
