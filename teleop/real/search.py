"""The latency and scales that make the twin look most like the robot: a coordinate
search over replays of the session (drive.py), scored by the mean SSIM over every
`frame_stride`-th frame: latency at unit scale, then the axial scale, then the bending
scale, then the latency again, each over its whole grid.

Each candidate drive is one replay of the session (physics of every step up to the last
compared frame, a render per compared frame); the candidates of each grid run in
parallel, one twin per worker process. The grids stay whole on purpose: with contact, a
bend a few per cent off sends the twin's tip along another path, and the score is a
narrow peak over flat ground (measured on a 240-step session: SSIM 0.965 at the true
bending scale, 0.46-0.58 at 0.05 and more away; a coarse-to-fine search on a 0.1 grid
settled on 0.8 instead of 0.95).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import asdict, dataclass, replace

import numpy as np
from tqdm import tqdm

from teleop.real.drive import Drive, replay, small_grey, ssim_scores
from teleop.real.session import RealSession


@dataclass(frozen=True)
class SearchConfig:
    max_latency_ms: float = 400.0   # latency candidates: 0 .. this, one control step apart
    scales: tuple[float, ...] = tuple(np.round(np.arange(0.80, 1.201, 0.025), 3))
    frame_stride: int = 3           # compare every n-th frame while searching
    workers: int = 0                # replay processes; 0: one per core, at most 2


_WORKER: dict = {}


def _init(phantom, twin_cfg, s, rows, grey) -> None:
    from twin.sim import Twin

    _WORKER.update(twin=Twin(phantom, twin_cfg), s=s, rows=rows, grey=grey)


def _score(drive: Drive) -> float:
    w = _WORKER
    return float(ssim_scores(w["s"], replay(w["twin"], w["s"], drive, w["rows"])["frames"], w["grey"]).mean())


def estimate(phantom: str, twin_cfg, s: RealSession, cfg: SearchConfig = SearchConfig(),
             progress: bool = False) -> dict:
    """The drive (latency_ms, axial_scale, bend_scale) with the highest mean SSIM, its
    score, and the number of replays it took. `twin_cfg`: the twin to replay in (nominal,
    or calibrated)."""
    rows = np.arange(0, len(s.camera_t), cfg.frame_stride)
    grey = {int(r): small_grey(s.frames[r]) for r in rows}
    args = (phantom, twin_cfg, replace(s, frames=s.frames[:0]), rows, grey)   # workers need no frames
    workers = cfg.workers or max(1, min(2, os.cpu_count() or 1))
    pool = mp.get_context("spawn").Pool(workers, initializer=_init, initargs=args) if workers > 1 else None
    if pool is None:
        _init(*args)
    cache: dict[Drive, float] = {}
    bar = tqdm(desc="calibration search", unit="replay", disable=not progress)
    lat_grid = np.arange(0.0, cfg.max_latency_ms + 1e-9, 1e3 / s.control_hz)
    best = Drive()
    try:
        for name, grid in (("latency_ms", lat_grid), ("axial_scale", cfg.scales), ("bend_scale", cfg.scales),
                           ("latency_ms", lat_grid)):
            cands = [replace(best, **{name: float(v)}) for v in grid]
            todo = [d for d in cands if d not in cache]
            cache.update(zip(todo, pool.map(_score, todo) if pool else map(_score, todo)))
            bar.update(len(todo))
            best = max(cands, key=cache.__getitem__)     # the first of equals, as the grid runs
    finally:
        bar.close()
        if pool:
            pool.close()
            pool.join()
        else:
            _WORKER.pop("twin").close()
        _WORKER.clear()
    return {**asdict(best), "score_ssim": cache[best], "replays": len(cache)}
