"""Can the CPU preset's language model read the mode of commands it never saw, from the
training paraphrase pool alone, and which of its weights have to learn for that?

A probe, not the policy: the CPU preset's random-init Gemma 2 (`endolift.policy.config`
sizes), its offline BPE tokenizer and the policy's full prompt (`prefix.prompt_text`),
mean-pooled into a linear mode head, trained to tell retraction from advance on
`paraphrases.instruction_variant` draws (distractors, word dropout 0.2) and tested on the
three held-out sets (`HELD_OUT`, `HELD_OUT_FRESH`, `HELD_OUT_DEV`). `--learn full` lets
every weight learn, token embeddings included, as `--train-language` does; `--learn lora`
only LoRA adapters on the attention and MLP (the policy's `LORA_MODULES`, rank 8), the
embeddings frozen at their random init, as in the conditioning stage. No image: the
question is the text path's alone.

    python3 scripts/research/probe_language.py --learn full --steps 600 --json
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch
from tqdm import tqdm
from transformers import Gemma2Config, Gemma2Model

from endolift.policy.config import BackboneConfig
from endolift.policy.paraphrases import HELD_OUT, HELD_OUT_DEV, HELD_OUT_FRESH, instruction_variant
from endolift.policy.prefix import LORA_MODULES, offline_tokenizer, prompt_text

SETS = {"heldout": HELD_OUT, "fresh": HELD_OUT_FRESH, "dev": HELD_OUT_DEV}


class ModeProbe(torch.nn.Module):
    def __init__(self, bb: BackboneConfig, learn: str):
        super().__init__()
        self.tok = offline_tokenizer(bb)
        cfg = Gemma2Config(vocab_size=len(self.tok), hidden_size=bb.text_width, intermediate_size=4 * bb.text_width,
                           num_hidden_layers=bb.text_layers, num_attention_heads=bb.text_heads,
                           num_key_value_heads=bb.text_kv_heads, head_dim=bb.text_head_dim,
                           max_position_embeddings=bb.max_text_tokens + 8, pad_token_id=self.tok.pad_token_id)
        lm = Gemma2Model(cfg)
        if learn == "lora":
            from peft import LoraConfig, get_peft_model

            lm = get_peft_model(lm, LoraConfig(r=bb.lora_rank, lora_alpha=bb.lora_alpha, lora_dropout=0.0,
                                               target_modules=rf".*\.({LORA_MODULES})"))
        self.lm, self.head, self.max_tokens = lm, torch.nn.Linear(bb.text_width, 1), bb.max_text_tokens

    def forward(self, texts: list[str]) -> torch.Tensor:
        """-> [B] retraction logits."""
        rows = [self.tok(prompt_text(t) + "\n", add_special_tokens=False)["input_ids"][: self.max_tokens]
                for t in texts]
        n = max(map(len, rows))
        ids = torch.full((len(rows), n), self.tok.pad_token_id, dtype=torch.long)
        mask = torch.zeros_like(ids)
        for i, r in enumerate(rows):
            ids[i, : len(r)], mask[i, : len(r)] = torch.tensor(r), 1
        h = self.lm(input_ids=ids, attention_mask=mask).last_hidden_state
        return self.head((h * mask[..., None]).sum(1) / mask.sum(1, keepdim=True))[:, 0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--learn", choices=("full", "lora"), default="full")
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    probe = ModeProbe(BackboneConfig(), args.learn)
    opt = torch.optim.AdamW([p for p in probe.parameters() if p.requires_grad], args.lr)
    rng, t0 = np.random.default_rng(args.seed), time.time()
    for _ in tqdm(range(args.steps), desc=f"mode probe ({args.learn})", disable=args.json):
        retract = rng.integers(2, size=args.batch).astype(bool)
        texts = [instruction_variant(bool(r), rng, distractors=True, word_dropout=0.2) for r in retract]
        loss = torch.nn.functional.binary_cross_entropy_with_logits(probe(texts), torch.tensor(retract).float())
        opt.zero_grad()
        loss.backward()
        opt.step()
    out = {"learn": args.learn, "steps": args.steps, "train_loss": round(loss.item(), 4),
           "wall_s": round(time.time() - t0)}
    with torch.no_grad():
        for name, commands in SETS.items():
            hits = {cat: [bool(p) == (m == "retract") for p, (_, m) in
                          zip((probe([t for t, _ in items]) > 0).tolist(), items)] for cat, items in commands.items()}
            out[name] = {"all": round(float(np.mean(sum(hits.values(), []))), 3),
                         **{cat: round(float(np.mean(h)), 3) for cat, h in hits.items()}}
    print(json.dumps(out) if args.json else json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
