"""`bench record`: the sustained write rate of the recorder with 480x480 frames and all
per-step data, flushes included, on real tip-camera frames."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from teleop.sessions.events import Source
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter, StepRow


def bench_record(phantom: str = "colon", steps: int = 600, compression: str = "blosc-lz4-bitshuffle",
                 out_dir: str | None = None) -> dict:
    from twin.demonstrator import Demonstrator
    from twin.sim import Twin
    from twin.tasks import Mode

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
