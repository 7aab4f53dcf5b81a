"""`bench record`: the sustained write rate of the recorder with 480x480 frames and all
per-step data, flushes included, on real tip-camera frames; `bench search`: the time and
accuracy of the real-session latency/scale search."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from teleop.sessions.events import Source
from teleop.sessions.schema import FRAME_COMPRESSIONS
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter, StepRow


def bench_record(phantom: str = "colon", steps: int = 600, compression: str = FRAME_COMPRESSIONS[0],
                 out_dir: str | None = None) -> dict:
    from twin.demonstrator import Demonstrator
    from twin.sim import Twin
    from twin.mode import Mode

    # frames from a real advance (compression depends on content), then the twin is done
    with Twin(phantom) as twin:
        obs = twin.reset(seed=0)
        ex = Demonstrator.for_twin(twin)
        samples = []
        for _ in range(32):
            after = twin.step(ex.act(obs, Mode.ADVANCE))
            samples.append((obs, after, twin.get_state()))
            obs = after
        meta = SessionMeta.from_twin(twin)
    cfg = RecorderConfig(frames=True, compression=compression)
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        path = Path(tmp) / "bench.h5"
        writer = SessionWriter.create(path, meta, cfg)
        writer.begin_episode(seed=0, options={}, kind="teleop", target=0, initial_state=samples[0][2],
                             initial_tip_pos=samples[0][0].tip_pos_m)
        t0 = time.perf_counter()
        for i in range(steps):
            before, after, state = samples[i % len(samples)]
            writer.append(StepRow.from_step(before, after, action=after.action, state=state, episode_index=0,
                                            instruction="normal navigation", mode=Mode.ADVANCE,
                                            source=Source.DEMONSTRATOR.value))
        writer.finalize()
        dt = time.perf_counter() - t0
        size = path.stat().st_size
    per_step = size / steps
    return {"phantom": phantom, "steps": steps, "compression": compression,
            "frames_per_s": round(steps / dt, 1), "bytes_per_step": int(per_step),
            "mb_per_min": round(per_step * meta.control_hz * 60 / 1e6, 1),
            "flushes": writer.flushes, "realtime_margin": round(steps / dt / meta.control_hz, 1),
            "frame_kb": round(per_step / 1e3, 1), "raw_frame_kb": round(np.prod((480, 480, 3)) / 1e3, 1)}


def bench_search(phantom: str = "colon", ticks: int = 240, latency_ms: float = 150.0, axial_scale: float = 1.1,
                 bend_scale: float = 0.95, seed: int = 0) -> dict:
    """`bench search`: the latency/scale search of `compare` and `calibrate` on a twin-made
    session with known distortions: its wall time and how close it comes."""
    from teleop.real.real_like import Distortion, make_real_like
    from teleop.real.search import estimate
    from twin.config import TwinConfig

    s = make_real_like(phantom, ticks, Distortion(latency_ms=latency_ms, axial_scale=axial_scale,
                                                  bend_scale=bend_scale, jitter_ms=5.0, drop_rate=0.05, seed=seed))
    t0 = time.perf_counter()
    est = estimate(phantom, TwinConfig(), s)
    wall = time.perf_counter() - t0
    return {"phantom": phantom, "ticks": ticks, "frames": len(s.camera_t), "search_s": round(wall, 1),
            "replays": est["replays"], "s_per_replay": round(wall / est["replays"], 2),
            "true": {"latency_ms": latency_ms, "axial_scale": axial_scale, "bend_scale": bend_scale},
            "found": {k: est[k] for k in ("latency_ms", "axial_scale", "bend_scale")},
            "score_ssim": round(est["score_ssim"], 4)}
