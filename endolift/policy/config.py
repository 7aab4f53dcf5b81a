"""Policy configuration: one frozen dataclass that owns every default and builds the
model, with the paper's preset, a CPU preset of the same architecture, and a tiny
`dummy` size for tests (openpi's pi0_config idea)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from typing import Any

from endolift.errors import PolicyConfigError
from twin.config import from_locked_dict

VARIANTS = ("endolift", "no-vtl", "modeflag")
PAPER_BACKBONE = "google/paligemma2-3b-pt-224"


@dataclass(frozen=True)
class BackboneConfig:
    """The PaliGemma 2 prefix. `weights` names a local folder (or HF-cache repo id) of
    pretrained weights; None builds the same classes from the sizes below, random init."""

    weights: str | None = None
    image_size: int = 64                 # px, square
    patch_size: int = 16                 # -> (image_size / patch_size)^2 image tokens
    vision_width: int = 128
    vision_layers: int = 2
    vision_heads: int = 4
    text_width: int = 128
    text_layers: int = 2
    text_heads: int = 4
    text_kv_heads: int = 2
    text_head_dim: int = 32
    vocab_size: int = 768                # the offline tokenizer's vocabulary
    max_text_tokens: int = 64            # prompt tokens after the image tokens
    lora_rank: int = 8                   # LoRA on the language model's attention and MLP
    lora_alpha: int = 16
    train_vision: bool = True            # random-init vision tower and projector learn fully

    @property
    def image_tokens(self) -> int:
        return (self.image_size // self.patch_size) ** 2


@dataclass(frozen=True)
class ActionExpertConfig:
    """The latent-conditioned rectified-flow action expert."""

    width: int = 128
    depth: int = 4
    heads: int = 4
    ffn_mult: int = 4
    horizon: int = 32                    # H
    action_dim: int = 3
    latent_dim: int = 32                 # VTL; 0 = the matched no-VTL ablation
    time_embed_dim: int = 64


@dataclass(frozen=True)
class FlowConfig:
    euler_steps: int = 20                # tau 1 -> 0 at inference
    free_bits_nats: float = 0.5          # KL floor per latent dimension, before the sum
    beta_max: float = 1e-3
    beta_ramp_steps: int = 500


@dataclass(frozen=True)
class PolicyConfig:
    preset: str = "cpu"
    variant: str = "endolift"
    backbone: BackboneConfig = BackboneConfig()
    expert: ActionExpertConfig = ActionExpertConfig()
    flow: FlowConfig = FlowConfig()
    action_scale: tuple[float, float, float] = (60.0, 150.0, 150.0)
    # the state token: the previous executed action (the paper), plus the robot's own
    # proprioception when set (`endolift.policy.proprio`: depth and bend, achieved and commanded),
    # then the route cue when set (`twin.route`: the planned route's direction from the tip)
    proprio: bool = False
    route: bool = False

    @property
    def state_dim(self) -> int:
        from endolift.policy.proprio import PROPRIO_DIM
        from twin.route import ROUTE_DIM

        return self.expert.action_dim + (PROPRIO_DIM if self.proprio else 0) + (ROUTE_DIM if self.route else 0)

    def __post_init__(self):
        if self.variant not in VARIANTS:
            raise PolicyConfigError(f"unknown variant {self.variant!r}; choose from {VARIANTS}")
        bb = self.backbone
        if bb.patch_size < 1 or bb.image_size < bb.patch_size or bb.image_size % bb.patch_size:
            raise PolicyConfigError(f"image size {bb.image_size} px must be a positive multiple of the patch "
                                    f"size {bb.patch_size} px")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "PolicyConfig":
        return from_locked_dict(cls, d)


def preset(name: str, variant: str = "endolift", weights: str | None = None) -> PolicyConfig:
    """`cpu`: sized so a replan fits in a 20 Hz step on a 2-core CPU; `paper`: PaliGemma 2
    3B at 224 px with the width-1024, 8-block, 16-head expert; `dummy`: tests."""
    latent = 0 if variant == "no-vtl" else 32
    if name == "cpu":
        return PolicyConfig("cpu", variant, BackboneConfig(), ActionExpertConfig(latent_dim=latent))
    if name == "paper":
        bb = BackboneConfig(weights=weights or PAPER_BACKBONE, image_size=224, patch_size=14, vision_width=1152,
                            text_width=2304, vocab_size=257152, max_text_tokens=64, lora_rank=16, lora_alpha=32,
                            train_vision=False)
        return PolicyConfig("paper", variant, bb, ActionExpertConfig(width=1024, depth=8, heads=16,
                                                                     latent_dim=latent, time_embed_dim=256))
    if name == "dummy":
        bb = BackboneConfig(image_size=32, patch_size=16, vision_width=32, vision_layers=1, vision_heads=2,
                            text_width=32, text_layers=1, text_heads=2, text_kv_heads=1, text_head_dim=16,
                            lora_rank=4, lora_alpha=8)
        return PolicyConfig("dummy", variant, bb, ActionExpertConfig(
            width=32, depth=2, heads=2, latent_dim=0 if variant == "no-vtl" else 8, time_embed_dim=16))
    raise PolicyConfigError(f"unknown preset {name!r}; choose cpu, paper or dummy")
