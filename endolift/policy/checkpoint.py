"""Saving and loading a policy folder:

    config.json     PolicyConfig
    model.pt        weights (CPU preset: all of them, small; paper preset: only what
                    training changed, LoRA and expert, the base comes from its weights)
    tokenizer/      the tokenizer the prompt was built with
    metadata.json   how it was made: commands, data, steps, metrics"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from endolift.policy.config import PolicyConfig
from endolift.errors import PolicyError


def trainable_state(model) -> dict:
    """Weights a policy folder must hold."""
    if model.cfg.backbone.weights is None:
        return model.state_dict()
    names = {n for n, p in model.named_parameters() if p.requires_grad}
    return {k: v for k, v in model.state_dict().items() if k in names}


def save_policy(model, folder: str | Path, metadata: dict) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.json").write_text(model.cfg.to_json())
    torch.save(trainable_state(model), folder / "model.pt")
    model.backbone.tokenizer.save_pretrained(folder / "tokenizer")
    (folder / "metadata.json").write_text(json.dumps(metadata, indent=2, ensure_ascii=False))
    return folder


def load_policy_model(folder: str | Path):
    from transformers import AutoTokenizer

    from endolift.policy.model import EndoLIFT
    from endolift.policy.prefix import Backbone

    folder = Path(folder)
    if not (folder / "config.json").is_file() or not (folder / "model.pt").is_file():
        raise PolicyError(f"{folder} is not a policy folder (needs config.json and model.pt)")
    try:
        cfg = PolicyConfig.from_dict(json.loads((folder / "config.json").read_text()))
    except (json.JSONDecodeError, TypeError, ValueError) as e:
        raise PolicyError(f"{folder}/config.json is not a policy config: {e}") from None
    tokenizer = None if cfg.backbone.weights else AutoTokenizer.from_pretrained(folder / "tokenizer",
                                                                                 local_files_only=True)
    model = EndoLIFT(cfg, Backbone.build(cfg.backbone, tokenizer=tokenizer))
    try:
        state = torch.load(folder / "model.pt", map_location="cpu", weights_only=True)
        missing, unexpected = model.load_state_dict(state, strict=cfg.backbone.weights is None)
    except Exception as e:  # noqa: BLE001  (torch raises many kinds for a damaged or mismatched file)
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise PolicyError(f"{folder}/model.pt is corrupt or does not fit its config.json: {first}") from None
    if unexpected:
        raise PolicyError(f"{folder}/model.pt has weights this model lacks: {unexpected[:3]}")
    meta = json.loads((folder / "metadata.json").read_text()) if (folder / "metadata.json").is_file() else {}
    return model.eval(), meta
