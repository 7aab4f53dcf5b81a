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


def bench_record_episodes(phantom: str = "colon", episodes: int = 2, seed: int = 0) -> dict:
    """`bench record --episodes N`: `record` itself (one worker, so one session file) with
    each renderer in the same run: steps per second of wall time, and per CPU second (the
    worker and its render process together), the rate a core gives."""
    import os

    from teleop.recording import RecordConfig, record
    from twin.config import RenderMode

    out = {"phantom": phantom, "episodes": episodes, "seed": seed}
    for name, mode in (("pybullet", RenderMode()), ("gl", RenderMode(renderer="gl")),
                       ("gl_pipelined", RenderMode(frame_latency_steps=1, renderer="gl"))):
        with tempfile.TemporaryDirectory() as tmp:
            cfg = RecordConfig(phantom=phantom, episodes=episodes, seed=seed, workers=1, render_mode=mode)
            cpu0, t0 = os.times(), time.perf_counter()
            summary = record(cfg, tmp, progress=False)
            wall, cpu1 = time.perf_counter() - t0, os.times()
        cpu = sum(cpu1[:4]) - sum(cpu0[:4])          # user + system, this process and its finished children
        out[name] = {"steps": summary["steps"], "success_rate": summary["success_rate"], "wall_s": round(wall, 1),
                     "steps_per_s": round(summary["steps"] / wall, 1),
                     "steps_per_cpu_s": round(summary["steps"] / cpu, 1)}
    return out


def bench_search(phantom: str = "colon", ticks: int = 240, latency_ms: float = 150.0, axial_scale: float = 1.1,
                 bend_scale: float = 0.95, seed: int = 0, session: str | None = None) -> dict:
    """`bench search`: the latency/scale search of `compare` and `calibrate` on a twin-made
    session with known distortions (or on `session`, a real-session file, whose truth is
    not known here): its wall time and how close it comes."""
    from teleop.real.drive import frame_ticks
    from teleop.real.real_like import Distortion, make_real_like
    from teleop.real.search import estimate
    from teleop.real.session import read_real
    from twin.config import COMPARE_RENDER, TwinConfig

    if session:
        s = read_real(session, frames_in_memory=False)
        phantom = s.phantom or phantom
    else:
        s = make_real_like(phantom, ticks, Distortion(latency_ms=latency_ms, axial_scale=axial_scale,
                                                      bend_scale=bend_scale, jitter_ms=5.0, drop_rate=0.05, seed=seed))
    t0 = time.perf_counter()
    est = estimate(phantom, COMPARE_RENDER.applied(TwinConfig()), s)      # as compare's
    wall = time.perf_counter() - t0
    out = {"phantom": phantom, "ticks": frame_ticks(s)[1], "frames": len(s.camera_t), "search_s": round(wall, 1),
           "replays": est["replays"], "window_steps": est["window_steps"],
           "s_per_replay": round(wall / est["replays"], 2)}
    if not session:
        out["true"] = {"latency_ms": latency_ms, "axial_scale": axial_scale, "bend_scale": bend_scale}
    return {**out, "found": {k: est[k] for k in ("latency_ms", "axial_scale", "bend_scale")},
            "score_ssim": round(est["score_ssim"], 4)}
