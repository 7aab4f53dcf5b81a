"""A baseline's folder and its policy:

    baseline.json   BaselineConfig (what `load_policy` recognizes a baseline folder by)
    model.pt        weights (with real encoder weights: only what training changed)
    tokenizer/      the prompt's tokenizer (Qwen3-VL methods)
    metadata.json   how it was made

`BaselinePolicy` implements the one policy interface (`endolift.policy.interface`) on the
paper's inputs: frame, instruction, previous action."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from endolift.baselines.model import LABELS, BaselineConfig, BaselineModel
from endolift.errors import PolicyError
from endolift.policy.interface import (Chunk, PolicyInputs, as_chunk, batch_texts, broadcast_rows, frame_batch,
                                       seeds_for)


def save_baseline(model: BaselineModel, folder: str | Path, metadata: dict) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "baseline.json").write_text(model.cfg.to_json())
    state = model.state_dict()
    if model.cfg.pretrained:
        names = {n for n, p in model.named_parameters() if p.requires_grad}
        state = {k: v for k, v in state.items() if k in names}
    torch.save(state, folder / "model.pt")
    tokenizer = getattr(model.encoder, "tokenizer", None)
    if tokenizer is not None:
        tokenizer.save_pretrained(folder / "tokenizer")
    (folder / "metadata.json").write_text(json.dumps(metadata, indent=2, ensure_ascii=False))
    return folder


def load_baseline(folder: str | Path) -> "BaselinePolicy":
    from transformers import AutoTokenizer

    folder = Path(folder)
    try:
        cfg = BaselineConfig.from_dict(json.loads((folder / "baseline.json").read_text()))
    except (OSError, json.JSONDecodeError, TypeError, ValueError) as e:
        raise PolicyError(f"{folder}/baseline.json is not a baseline config: {e}") from None
    tokenizer = None
    if (folder / "tokenizer").is_dir():
        tokenizer = AutoTokenizer.from_pretrained(folder / "tokenizer", local_files_only=True)
    model = BaselineModel(cfg, tokenizer)
    try:
        state = torch.load(folder / "model.pt", map_location="cpu", weights_only=True)
        model.load_state_dict(state, strict=not cfg.pretrained)
    except Exception as e:  # noqa: BLE001  (torch raises many kinds for a damaged or mismatched file)
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise PolicyError(f"{folder}/model.pt is missing, corrupt or does not fit its baseline.json: {first}") from None
    meta = json.loads((folder / "metadata.json").read_text()) if (folder / "metadata.json").is_file() else {}
    return BaselinePolicy(model.eval(), meta)


class BaselinePolicy:
    def __init__(self, model: BaselineModel, metadata: dict | None = None):
        self.model, self.cfg, self.metadata = model, model.cfg, metadata or {}
        self.name = LABELS[self.cfg.method]
        self.scale = np.asarray(self.cfg.action_scale, dtype=np.float64)
        self.inputs = PolicyInputs(instruction="none" if self.cfg.encoder == "dino" else "text",
                                   image_size=self.cfg.image_size, horizon=self.cfg.head.horizon,
                                   action_scale=tuple(self.cfg.action_scale))

    def predict(self, rgb, instruction, prev_action, seed=0, proprio=None, route=None) -> Chunk:
        arr = frame_batch(rgb, self.inputs.image_size)
        b = len(arr)
        images = torch.from_numpy(np.ascontiguousarray(arr.transpose(0, 3, 1, 2)))
        texts = batch_texts(instruction, b)
        state = np.clip(broadcast_rows(prev_action, b, 3, "actions") / self.scale, -1, 1)
        h = self.cfg.head
        per_frame = seeds_for(seed, b)
        if per_frame is None:
            x1 = torch.randn((b, h.horizon, h.action_dim), generator=torch.Generator().manual_seed(int(seed)))
        else:
            x1 = torch.stack([torch.randn((h.horizon, h.action_dim), generator=torch.Generator().manual_seed(s))
                              for s in per_frame])
        norm = self.model.sample_actions(images, texts, torch.from_numpy(state.astype(np.float32)), x1)
        return as_chunk(norm.numpy(), self.scale, np.asarray(rgb).ndim == 3)
