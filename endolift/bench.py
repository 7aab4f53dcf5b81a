"""`bench policy`, the policy layer's benchmark (`twin.bench` and `teleop.bench` hold the
others): the latency of one chunk (prefix once, then 20 Euler steps) at the
runtime's batch of two (the active instruction and the standby), on the runtime's one
intra-op thread, alone and with the twin running beside it (a demonstrator episode with
480x480 frames at the 20 Hz control rate, in its own process, as in the hand-off demo);
and the parameter count of each preset (the paper preset counted from its config, on
the meta device, so no 3B weights are needed)."""

from __future__ import annotations

import multiprocessing as mp
import statistics
import time

import numpy as np
import torch

from endolift.policy.proprio import PROPRIO_DIM
from twin.errors import TwinError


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


def _twin_beside(ready, stop, render_mode) -> None:
    """The twin as the hand-off demo runs it: demonstrator steps with frames, paced to 20 Hz."""
    from teleop.pacing import RateKeeper
    from twin.calibration import default_config
    from twin.demonstrator import Demonstrator
    from twin.sim import Twin
    from twin.mode import Mode

    with Twin("colon", render_mode.applied(default_config())) as twin:
        pace = RateKeeper(twin.cfg.physics.control_hz)
        ready.set()
        while not stop.is_set():
            obs = twin.reset(seed=0)
            demonstrator = Demonstrator.for_twin(twin)
            for _ in range(400):
                if stop.is_set():
                    break
                obs = twin.step(demonstrator.act(obs, Mode.ADVANCE))
                pace.wait()


def _chunk_times(policy, runs: int, batch: int) -> list[float]:
    rgb = np.random.default_rng(0).integers(0, 255, (batch, 480, 480, 3), dtype=np.uint8)
    proprio = np.zeros(PROPRIO_DIM, np.float32) if policy.cfg.proprio else None     # the scope at rest
    route = np.array([0.0, 0.0, 1.0], np.float32) if policy.cfg.route else None     # the route straight ahead
    texts = ["urgent retraction", "forward navigation"][:batch]
    times = []
    for k in range(runs + 5):
        t0 = time.perf_counter()
        policy.predict(rgb, texts, [0.0, 0.0, 0.0], seed=k, proprio=proprio, route=route)
        if k >= 5:                              # warm-up calls excluded
            times.append((time.perf_counter() - t0) * 1e3)
    return times


def _p50_p95(times: list[float]) -> tuple[float, float]:
    return round(statistics.median(times), 2), round(float(np.percentile(times, 95)), 2)


def bench_policy(checkpoint: str | None = None, runs: int = 50, batch: int = 2, threads: int = 1,
                 beside_twin: bool = True, render_mode=None) -> dict:
    """`threads`: torch intra-op threads (the runtime's inference process uses 1);
    `render_mode` (`twin.config.RenderMode`): how the twin beside it makes its frames."""
    from endolift.policy import Policy
    from twin.config import RenderMode

    render_mode = render_mode or RenderMode()
    policy, name = (Policy.load(checkpoint), checkpoint) if checkpoint else (Policy.shipped(realtime=True),
                                                                             "shipped, distilled (real-time)")
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        p50, p95 = _p50_p95(_chunk_times(policy, runs, batch))
        beside = {}
        if beside_twin:
            ctx = mp.get_context("spawn")
            ready, stop = ctx.Event(), ctx.Event()
            # not daemonic: the gl twin starts its own render process
            proc = ctx.Process(target=_twin_beside, args=(ready, stop, render_mode))
            proc.start()
            try:
                while not ready.wait(0.5):
                    if not proc.is_alive():
                        raise TwinError(f"bench policy: the twin beside the policy exited (code {proc.exitcode}) "
                                        "before its first step")
                time.sleep(1.0)                 # past the first frames' set-up
                b50, b95 = _p50_p95(_chunk_times(policy, runs, batch))
                if not proc.is_alive():
                    raise TwinError(f"bench policy: the twin beside the policy exited (code {proc.exitcode}) while "
                                    "the chunks were timed")
            finally:
                stop.set()
                proc.join(30)
                if proc.is_alive():
                    proc.terminate()
            beside = {"chunk_ms_p50_beside_twin": b50, "chunk_ms_p95_beside_twin": b95,
                      "twin_beside": {"frame_latency_steps": render_mode.frame_latency_steps,
                                      "renderer": render_mode.renderer}}
    finally:
        torch.set_num_threads(before)
    return {"policy": name, "preset": policy.cfg.preset, "variant": policy.cfg.variant, "runs": runs,
            "batch": batch, "chunk_ms_p50": p50, "chunk_ms_p95": p95, **beside,
            "euler_steps": policy.cfg.flow.euler_steps, "image_px": policy.cfg.backbone.image_size,
            "expert": {"width": policy.cfg.expert.width, "depth": policy.cfg.expert.depth},
            "threads": threads,
            "parameters": {name_: preset_parameters(name_) for name_ in ("cpu", "paper")}}
