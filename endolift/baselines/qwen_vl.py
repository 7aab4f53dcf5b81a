"""The image-language representation of the two Qwen3-VL baselines ("Baselines and
Ablations": Qwen3-VL + MLP head, Qwen3-VL + GR00T-style flow head).

transformers' `Qwen3VLModel` (ViT with 2D RoPE and 2x2 patch merging, DeepStack
injection of intermediate vision features, a Qwen3 decoder with interleaved M-RoPE). With
`weights=None` it is built from the small sizes below, random init, with the project's
offline tokenizer: a stand-in with Qwen3-VL's design at a size that trains on a CPU,
not Qwen3-VL's pretrained representation. Real weights load from a local folder only
(`Qwen3VLModel` or `Qwen3VLForConditionalGeneration` checkpoint, its tokenizer and image
processor config); nothing is downloaded.

    prefix = QwenVLPrefix.build(QwenVLConfig())
    tokens, mask = prefix(images_uint8, ["advance the scope", "pull back"])   # [B, L, D], [B, L]
    features = prefix.pooled(tokens, mask)                                    # [B, D], for the MLP head
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from endolift.errors import PolicyError
from endolift.policy.prefix import prompt_text

VOCAB = 768                  # the offline tokenizer's vocabulary (as the CPU preset's)
ROPE_THETA = 10000.0         # Qwen3's 5e6 suits 256k contexts; at ~100 positions most bands would not turn


@dataclass(frozen=True)
class QwenVLConfig:
    """Sizes of the random-init model. With `weights` set, the folder's own config decides the
    architecture and only `image_size` and `max_text_tokens` apply."""

    weights: str | None = None           # local folder of real Qwen3-VL weights; None = random init
    image_size: int = 64                 # px, square; images of another size are resized to it
    patch_size: int = 8                  # px per ViT patch side
    spatial_merge_size: int = 2          # patches merged per side -> (64/8)^2 / 2^2 = 16 image tokens
    temporal_patch_size: int = 2         # frames per patch; a still image is repeated to this many
    vision_width: int = 128              # ViT hidden size
    vision_layers: int = 2
    vision_heads: int = 4
    text_width: int = 128                # decoder hidden size = the token width D
    text_layers: int = 2
    text_heads: int = 4
    text_kv_heads: int = 2               # grouped-query attention
    text_head_dim: int = 32              # mrope_section splits head_dim / 2 in Qwen's 3:2.5:2.5 ratio
    max_text_tokens: int = 64            # prompt tokens after the image tokens (truncated beyond)

    @property
    def image_tokens(self) -> int:
        return (self.image_size // self.patch_size) ** 2 // self.spatial_merge_size ** 2


def _mrope_section(head_dim: int) -> list[int]:
    """Qwen3-VL's [24, 20, 20] of 64 rotary pairs (t, h, w), scaled to head_dim / 2."""
    half = head_dim // 2
    h = w = round(half * 20 / 64)
    return [half - h - w, h, w]


def _deepstack_layers(vision_layers: int, text_layers: int) -> list[int]:
    """Up to three evenly spaced intermediate vision layers (Qwen3-VL-4B: [5, 11, 17] of 24);
    each feeds one early decoder layer, so no more than there are decoder layers."""
    n = min(3, vision_layers - 1, text_layers)
    return [round((k + 1) * vision_layers / (n + 1)) - 1 for k in range(n)]


def offline_qwen_tokenizer():
    from types import SimpleNamespace

    from endolift.policy.prefix import offline_tokenizer

    return offline_tokenizer(SimpleNamespace(vocab_size=VOCAB))      # <pad> <bos> <eos> <image> = 0..3


def _small_qwen3_vl(cfg: QwenVLConfig, tokenizer):
    from transformers import Qwen3VLConfig, Qwen3VLModel

    grid = cfg.image_size // cfg.patch_size
    if grid * cfg.patch_size != cfg.image_size or grid % cfg.spatial_merge_size:
        raise PolicyError(f"a {cfg.image_size}px image does not split into {cfg.patch_size}px patches merged "
                          f"{cfg.spatial_merge_size}x{cfg.spatial_merge_size}")
    vision = dict(depth=cfg.vision_layers, hidden_size=cfg.vision_width, intermediate_size=4 * cfg.vision_width,
                  num_heads=cfg.vision_heads, patch_size=cfg.patch_size, spatial_merge_size=cfg.spatial_merge_size,
                  temporal_patch_size=cfg.temporal_patch_size, out_hidden_size=cfg.text_width,
                  num_position_embeddings=grid * grid,       # the learned grid is exactly the image's
                  deepstack_visual_indexes=_deepstack_layers(cfg.vision_layers, cfg.text_layers),
                  rope_parameters={"rope_type": "axial", "rope_theta": ROPE_THETA})
    text = dict(vocab_size=len(tokenizer), hidden_size=cfg.text_width, intermediate_size=4 * cfg.text_width,
                num_hidden_layers=cfg.text_layers, num_attention_heads=cfg.text_heads,
                num_key_value_heads=cfg.text_kv_heads, head_dim=cfg.text_head_dim,
                max_position_embeddings=cfg.image_tokens + cfg.max_text_tokens + 8,
                pad_token_id=tokenizer.pad_token_id, use_cache=False,
                rope_parameters={"rope_type": "default", "rope_theta": ROPE_THETA,
                                 "mrope_section": _mrope_section(cfg.text_head_dim), "mrope_interleaved": True})
    config = Qwen3VLConfig(vision_config=vision, text_config=text,
                           image_token_id=tokenizer.convert_tokens_to_ids("<image>"))
    return Qwen3VLModel(config)


def load_pretrained(weights: str):
    """(Qwen3VLModel, tokenizer, (mean, std)) from a local folder; offline only."""
    from transformers import AutoTokenizer, Qwen3VLForConditionalGeneration, Qwen3VLModel

    folder = Path(weights)
    if not (folder / "config.json").is_file():
        what = "has no config.json" if folder.is_dir() else "does not exist"
        raise PolicyError(f"the Qwen3-VL weights folder {weights} {what}; nothing is downloaded at run time: "
                          "copy a Qwen3-VL checkpoint folder (config, weights, tokenizer) here and pass its path")
    try:
        arch = json.loads((folder / "config.json").read_text()).get("architectures") or []
        if "Qwen3VLForConditionalGeneration" in arch:
            model = Qwen3VLForConditionalGeneration.from_pretrained(weights, local_files_only=True).model
        else:
            model = Qwen3VLModel.from_pretrained(weights, local_files_only=True)
        tokenizer = AutoTokenizer.from_pretrained(weights, local_files_only=True)
    except (OSError, ValueError) as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise PolicyError(f"cannot load Qwen3-VL from the folder {weights}: {reason}") from None
    norm = (0.5, 0.5)
    proc = folder / "preprocessor_config.json"
    if proc.is_file():
        spec = json.loads(proc.read_text())
        norm = (spec.get("image_mean", 0.5), spec.get("image_std", 0.5))
    return model.float(), tokenizer, norm


class QwenVLPrefix(nn.Module):
    """tokens [B, L, D], mask [B, L] = Qwen3-VL's last hidden states over
    [bos] + [vision_start] + image tokens + [vision_end] + prompt (the bracket tokens where the
    tokenizer has them), right-padded."""

    def __init__(self, cfg: QwenVLConfig, model, tokenizer, mean=0.5, std=0.5):
        super().__init__()
        self.cfg, self.model, self.tokenizer = cfg, model, tokenizer
        vc = model.config.vision_config
        self.patch, self.merge, self.frames = vc.patch_size, vc.spatial_merge_size, vc.temporal_patch_size
        if cfg.image_size % (self.patch * self.merge):
            raise PolicyError(f"the model takes images in multiples of {self.patch * self.merge}px, "
                              f"the config says {cfg.image_size}px")
        # per-channel [3, 1, 1]; not in the state dict, the folder or the build decides them
        for name, v in (("mean", mean), ("std", std)):
            self.register_buffer(name, torch.as_tensor(v, dtype=torch.float32).reshape(-1, 1, 1).expand(3, 1, 1)
                                 .clone(), persistent=False)
        # Qwen's chat template brackets the image pads; the offline tokenizer has no such tokens
        vocab = tokenizer.get_vocab()
        self._open = [vocab[t] for t in ("<|vision_start|>",) if t in vocab]
        self._close = [vocab[t] for t in ("<|vision_end|>",) if t in vocab]
        self._bos = [tokenizer.bos_token_id] if tokenizer.bos_token_id is not None else []

    @classmethod
    def build(cls, cfg: QwenVLConfig, tokenizer=None) -> "QwenVLPrefix":
        if cfg.weights is not None:
            model, tok, (mean, std) = load_pretrained(cfg.weights)
            return cls(cfg, model, tok, mean, std)
        tokenizer = tokenizer if tokenizer is not None else offline_qwen_tokenizer()
        return cls(cfg, _small_qwen3_vl(cfg, tokenizer), tokenizer)

    @property
    def width(self) -> int:
        return self.model.config.text_config.hidden_size

    def patchify(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """uint8 [B, 3, S, S] -> pixel_values [B * gh * gw, 3 * T * p * p], image_grid_thw [B, 3],
        in `Qwen2VLImageProcessor.patchify`'s order (so real weights see what their processor gives)."""
        x = images.to(self.mean.device).float() / 255.0
        s = self.cfg.image_size
        if x.shape[-2:] != (s, s):
            x = F.interpolate(x, size=(s, s), mode="bicubic", align_corners=False, antialias=True).clamp(0, 1)
        x = (x - self.mean) / self.std
        b, c, p, m = x.shape[0], x.shape[1], self.patch, self.merge
        g = s // p
        x = x.reshape(b, c, g // m, m, p, g // m, m, p).permute(0, 2, 5, 3, 6, 1, 4, 7)
        # [B, g/m, g/m, m, m, C, p, p]: merge windows contiguous, so the merger sees 2x2 neighbours
        x = x.unsqueeze(6).expand(-1, -1, -1, -1, -1, -1, self.frames, -1, -1)      # a still image, T frames
        pixels = x.reshape(b * g * g, c * self.frames * p * p)
        grid = torch.tensor([[1, g, g]], dtype=torch.long).expand(b, 3)
        return pixels, grid

    def tokenize(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """input_ids, attention_mask and mm_token_type_ids (1 on image tokens) [B, L], right-padded."""
        tok, n_img = self.tokenizer, self.cfg.image_size ** 2 // (self.patch * self.merge) ** 2
        image = self._open + [self.model.config.image_token_id] * n_img + self._close
        rows = []
        for text in instructions:
            ids = tok(prompt_text(text), add_special_tokens=False)["input_ids"][: self.cfg.max_text_tokens]
            rows.append(self._bos + image + ids)
        n = max(len(r) for r in rows)
        pad = tok.pad_token_id if tok.pad_token_id is not None else 0
        ids = torch.full((len(rows), n), pad, dtype=torch.long)
        mask = torch.zeros((len(rows), n), dtype=torch.long)
        for i, r in enumerate(rows):
            ids[i, : len(r)] = torch.tensor(r)
            mask[i, : len(r)] = 1
        types = (ids == self.model.config.image_token_id).int()
        return ids, mask, types

    def forward(self, images: torch.Tensor, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """images uint8 [B, 3, S, S], one instruction each -> tokens [B, L, D] float, mask [B, L] bool."""
        if images.ndim != 4 or images.shape[1] != 3 or len(instructions) != images.shape[0]:
            raise PolicyError(f"expected [B, 3, S, S] images with one instruction each, got {tuple(images.shape)} "
                              f"and {len(instructions)} instructions")
        ids, mask, types = self.tokenize(instructions)
        pixels, grid = self.patchify(images)
        device = self.mean.device
        # mm_token_type_ids is what makes transformers compute the 3D (t, h, w) M-RoPE positions
        out = self.model(input_ids=ids.to(device), attention_mask=mask.to(device), pixel_values=pixels,
                         image_grid_thw=grid.to(device), mm_token_type_ids=types.to(device), use_cache=False)
        return out.last_hidden_state, mask.to(device).bool()

    @staticmethod
    def pooled(tokens: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """The mean over the unmasked tokens, [B, D]."""
        w = mask.to(tokens.dtype).unsqueeze(-1)
        return (tokens * w).sum(1) / w.sum(1).clamp_min(1.0)
