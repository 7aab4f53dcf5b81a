"""`bench policy`: the latency of one chunk (prefix once, then 20 Euler steps) at batch
1, and the parameter count of each preset (the paper preset counted from its config,
on the meta device, so no 3B weights are needed)."""

from __future__ import annotations

import statistics
import time

import numpy as np
import torch

from endolift.policy.proprio import PROPRIO_DIM


def preset_parameters(name: str) -> dict:
    from endolift.policy.config import preset
    from endolift.policy.action_expert import ActionExpert, Posterior
    from endolift.policy.model import EndoLIFT

    cfg = preset(name)
    if name != "paper":
        torch.manual_seed(0)
        m = EndoLIFT(cfg)
        return {"total": sum(p.numel() for p in m.parameters()),
                "trainable": sum(p.numel() for p in m.parameters() if p.requires_grad)}
    from transformers import Gemma2Config, PaliGemmaConfig, PaliGemmaForConditionalGeneration, SiglipVisionConfig

    # PaliGemma 2 3B at 224 px from its published sizes, on the meta device: no weights, no memory
    vision = SiglipVisionConfig(hidden_size=1152, intermediate_size=4304, num_hidden_layers=27,
                                num_attention_heads=16, image_size=224, patch_size=14, projection_dim=2304)
    text = Gemma2Config(vocab_size=257216, hidden_size=2304, intermediate_size=9216, num_hidden_layers=26,
                        num_attention_heads=8, num_key_value_heads=4, head_dim=256)
    with torch.device("meta"):
        vlm = PaliGemmaForConditionalGeneration(PaliGemmaConfig(vision_config=vision.to_dict(),
                                                                text_config=text.to_dict(),
                                                                image_token_index=257152, projection_dim=2304))
        head = [ActionExpert(cfg.expert, 2304), Posterior(cfg.expert)]
    backbone = sum(p.numel() for p in vlm.parameters())
    expert = sum(p.numel() for m in head for p in m.parameters())
    return {"total": backbone + expert, "backbone": backbone, "expert_and_posterior": expert}


def bench_policy(checkpoint: str | None = None, runs: int = 50) -> dict:
    from endolift.policy import SHIPPED, Policy

    if checkpoint:
        policy, name = Policy.load(checkpoint), checkpoint
    elif SHIPPED.is_dir():
        policy, name = Policy.shipped(), "shipped"
    else:
        from endolift.policy.config import preset
        from endolift.policy.model import EndoLIFT

        torch.manual_seed(0)
        policy, name = Policy(EndoLIFT(preset("cpu"))), "fresh cpu preset"
    rgb = np.random.default_rng(0).integers(0, 255, (480, 480, 3), dtype=np.uint8)
    proprio = np.zeros(PROPRIO_DIM, np.float32) if policy.cfg.proprio else None     # the scope at rest
    route = np.array([0.0, 0.0, 1.0], np.float32) if policy.cfg.route else None     # the route straight ahead
    times = []
    for k in range(runs + 5):
        t0 = time.perf_counter()
        policy.predict(rgb, "urgent retraction", [0.0, 0.0, 0.0], seed=k, proprio=proprio, route=route)
        if k >= 5:                              # warm-up calls excluded
            times.append((time.perf_counter() - t0) * 1e3)
    return {"policy": name, "preset": policy.cfg.preset, "variant": policy.cfg.variant, "runs": runs,
            "chunk_ms_p50": round(statistics.median(times), 2), "chunk_ms_p95": round(float(np.percentile(times, 95)), 2),
            "euler_steps": policy.cfg.flow.euler_steps, "image_px": policy.cfg.backbone.image_size,
            "threads": torch.get_num_threads(),
            "parameters": {name_: preset_parameters(name_) for name_ in ("cpu", "paper")}}
