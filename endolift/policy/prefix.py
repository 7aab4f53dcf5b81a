"""The image-language prefix: transformers' PaliGemma classes with LoRA (peft).

The prompt holds the image tokens, the active instruction, the action-channel
definition and the request for the next normalized chunk; the final hidden sequence
of the language model is the prefix P_t [B, L, d_p]. The paper preset loads
`google/paligemma2-3b-pt-224` from a local folder or the Hugging Face cache, never from
the network; the CPU preset builds the same classes from a small config (random init)
with the offline tokenizer."""

from __future__ import annotations

from pathlib import Path

import warnings

import torch
from torch import nn

from endolift.policy.config import BackboneConfig
from endolift.errors import PolicyError

CHANNELS = ("channels: a_fwd axial, negative advances, positive retracts; a_ud bends up and down; "
            "a_lr bends left and right")
REQUEST = "next 32 normalized actions:"
NEUTRAL = "follow the mode flag"          # ModeFlag's constant prompt (no instruction text)
LORA_MODULES = "q_proj|k_proj|v_proj|o_proj|gate_proj|up_proj|down_proj"      # attention and MLP
LORA_TARGETS = rf".*language_model.*\.({LORA_MODULES})"


def prompt_text(instruction: str) -> str:
    head = instruction.strip() if instruction.strip() else NEUTRAL
    return f"{head}. {CHANNELS}. {REQUEST}"


def offline_tokenizer(cfg: BackboneConfig):
    """The CPU preset's tokenizer, fitted on the instruction pools and the prompt template."""
    from endolift.policy.paraphrases import tokenizer_corpus
    from endolift.policy.tokenizer import build_tokenizer

    return build_tokenizer(cfg.vocab_size, tokenizer_corpus() + [CHANNELS, REQUEST, NEUTRAL])


def _small_paligemma(cfg: BackboneConfig, tokenizer):
    from transformers import Gemma2Config, PaliGemmaConfig, PaliGemmaForConditionalGeneration, SiglipVisionConfig

    vision = SiglipVisionConfig(hidden_size=cfg.vision_width, intermediate_size=4 * cfg.vision_width,
                                num_hidden_layers=cfg.vision_layers, num_attention_heads=cfg.vision_heads,
                                image_size=cfg.image_size, patch_size=cfg.patch_size, projection_dim=cfg.text_width)
    text = Gemma2Config(vocab_size=len(tokenizer), hidden_size=cfg.text_width, intermediate_size=4 * cfg.text_width,
                        num_hidden_layers=cfg.text_layers, num_attention_heads=cfg.text_heads,
                        num_key_value_heads=cfg.text_kv_heads, head_dim=cfg.text_head_dim,
                        max_position_embeddings=cfg.image_tokens + cfg.max_text_tokens + 8,
                        pad_token_id=tokenizer.pad_token_id, bos_token_id=tokenizer.bos_token_id,
                        eos_token_id=tokenizer.eos_token_id)
    config = PaliGemmaConfig(vision_config=vision.to_dict(), text_config=text.to_dict(),
                             image_token_index=tokenizer.convert_tokens_to_ids("<image>"),
                             projection_dim=cfg.text_width)
    config.vision_config._attn_implementation = "sdpa"     # Gemma 2 keeps eager (logit soft-capping)
    return PaliGemmaForConditionalGeneration(config)


def load_pretrained(weights: str):
    """PaliGemma (model, tokenizer) from a local folder or the HF cache; offline only."""
    from transformers import AutoTokenizer, PaliGemmaForConditionalGeneration

    try:
        model = PaliGemmaForConditionalGeneration.from_pretrained(weights, local_files_only=True)
        tokenizer = AutoTokenizer.from_pretrained(weights, local_files_only=True)
    except (OSError, ValueError) as e:
        where = f"folder {weights}" if Path(weights).exists() else f"Hugging Face cache entry {weights}"
        raise PolicyError(
            f"PaliGemma 2 weights not found in the {where} ({type(e).__name__}); nothing is downloaded at run time: "
            f"on a machine with network, accept the licence of {weights if '/' in weights else 'the model'} on "
            "huggingface.co, run `huggingface-cli download google/paligemma2-3b-pt-224 --local-dir DIR`, "
            "copy DIR here and pass --weights DIR") from None
    return model, tokenizer


class Backbone(nn.Module):
    """P_t = PaliGemma(image, prompt) with LoRA on the language model."""

    def __init__(self, cfg: BackboneConfig, vlm, tokenizer):
        super().__init__()
        from peft import LoraConfig, get_peft_model

        self.cfg, self.tokenizer = cfg, tokenizer
        vc = vlm.config.vision_config
        if (vc.image_size, vc.patch_size) != (cfg.image_size, cfg.patch_size):
            raise PolicyError(f"the backbone takes {vc.image_size}px images in {vc.patch_size}px patches, the config "
                              f"says {cfg.image_size}/{cfg.patch_size}")
        self.image_token_id = vlm.config.image_token_id
        lora = LoraConfig(r=cfg.lora_rank, lora_alpha=cfg.lora_alpha, lora_dropout=0.0, target_modules=LORA_TARGETS)
        with warnings.catch_warnings():   # peft asks transformers a deprecated question on every build
            warnings.filterwarnings("ignore", message=".*is_gradient_checkpointing.*", category=FutureWarning)
            self.vlm = get_peft_model(vlm, lora)      # freezes the base, adds the adapters
        if cfg.train_vision:       # a random-init tower has nothing to keep: it learns in full
            inner = self.vlm.base_model.model.model
            for module in (inner.vision_tower, inner.multi_modal_projector):
                for p in module.parameters():
                    p.requires_grad_(True)
        self.width = vlm.config.text_config.hidden_size

    @classmethod
    def build(cls, cfg: BackboneConfig, tokenizer=None) -> "Backbone":
        if cfg.weights is not None:
            vlm, tok = load_pretrained(cfg.weights)
            return cls(cfg, vlm, tok)
        if tokenizer is None:
            tokenizer = offline_tokenizer(cfg)
        return cls(cfg, _small_paligemma(cfg, tokenizer), tokenizer)

    def tokenize(self, instructions: list[str]) -> tuple[torch.Tensor, torch.Tensor]:
        """[B, N_img + 1 + T] input ids (image tokens, BOS, prompt, newline) and mask, right-padded."""
        tok = self.tokenizer
        rows = []
        for text in instructions:
            ids = tok(prompt_text(text) + "\n", add_special_tokens=False)["input_ids"][: self.cfg.max_text_tokens]
            rows.append([self.image_token_id] * self.cfg.image_tokens + [tok.bos_token_id] + ids)
        n = max(len(r) for r in rows)
        ids = torch.full((len(rows), n), tok.pad_token_id, dtype=torch.long)
        mask = torch.zeros((len(rows), n), dtype=torch.long)
        for i, r in enumerate(rows):
            ids[i, : len(r)] = torch.tensor(r)
            mask[i, : len(r)] = 1
        return ids, mask

    def forward(self, images: torch.Tensor, input_ids: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """images [B, 3, S, S] uint8 -> prefix [B, L, d_p]."""
        pixels = images.float() / 127.5 - 1.0                   # SigLIP normalization (mean 0.5, std 0.5)
        inner = self.vlm.base_model.model.model
        out = inner(input_ids=input_ids, pixel_values=pixels.to(next(self.parameters()).dtype), attention_mask=mask)
        return out.last_hidden_state
