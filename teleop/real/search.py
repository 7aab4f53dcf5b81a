"""The latency and scales that make the twin look most like the robot: a search over
replays of the session (drive.py), scored by the mean SSIM of the twin's frames against
the real ones, coarse to fine, on the session up to `window_steps` steps after its first
commanded motion (the search window; the whole session when it is shorter). On the
window's first third (at least `coarse_min_steps`): both scales at once on a 0.1 grid,
then each in turn (a coordinate search, again until a pass changes nothing) on a 0.05 grid
around the best; then each in turn on the fine grid around that, on the whole window.
Every replay scores every latency at once.

Why a window: the drive's distortion is the robot's, the same all session, and a replay
costs its length (the twin's physics runs about 90 steps/s here), so a search over the
whole of a five-minute session would take a quarter of an hour. The window bounds it;
`compare` checks the latency on the whole session with the replay its report makes anyway
(compare.py).

Latency costs no replays of its own: the twin starts at rest and holds still until the
first command arrives, so the replay at latency l steps is the zero-latency replay
delayed by l steps, bit for bit (measured: depth and bend identical at every step). One
zero-latency replay, rendered every `frame_stride`-th step, is scored at each latency l by
pairing its frame of step t with the real frame of step t + l.

Why coarse on a prefix: with contact, a bend a few per cent off sends the twin's tip along
another path, and over a whole session the score is a narrow peak over flat ground
(measured on a 240-step session: SSIM 0.965 at the true bending scale, 0.46-0.58 at 0.05
and more away; a coarse search on the whole session settled on bending 0.8 instead of
0.95). Over its first 60 steps the paths have not parted yet: 0.974 at 0.95, 0.64 and 0.62
at 0.90 and 1.00, falling off further out, so a coarse grid's best lies next to the
truth. Why both scales at once first: one scale searched with the other 0.1 off peaks at
the wrong value (axial 1.15 instead of 1.1 with bending at 1.0 instead of 0.9), and the
coordinate search then stays there. The twin renders at the compared size (drive.SMALL) while searching: the search
ranks drives, and the report's similarity at the fitted drive is measured on full frames
(compare.py). The candidates of each grid run in parallel, one twin per worker process.
"""

from __future__ import annotations

import multiprocessing as mp
import multiprocessing.util
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, replace

import numpy as np
from tqdm import tqdm

from teleop.errors import SessionError
from teleop.real.drive import SMALL, Drive, Similarity, drive_ticks, frame_ticks, small_grey
from teleop.real.session import RealSession


@dataclass(frozen=True)
class SearchConfig:
    max_latency_ms: float = 400.0   # latency candidates: 0 .. this, one control step apart
    scales: tuple[float, ...] = tuple(np.round(np.arange(0.80, 1.201, 0.025), 3))
    coarse_every: int = 2           # the middle grid: every n-th of `scales`; the coarse one every 2n-th
    window_steps: int = 240         # the search replays the session up to this many steps after its first motion
    coarse_min_steps: int = 60      # the coarse search's prefix: the window's first third, at least this many steps
    refine_span: int = 2            # the fine search: this many grid steps either side of the coarse best
    frame_stride: int = 6           # the twin renders every n-th step while searching
    max_passes: int = 2             # axial then bending grid, at most this often per stage
    workers: int = 0                # replay processes; 0: one per core, at most 2


_WORKER: dict = {}


def _init(phantom, twin_cfg, s, ticks, lags, real_by_tick) -> None:
    from twin.sim import Twin

    # synchronous: a frame every `frame_stride`-th step gains nothing from pipelining, whose
    # render processes then take the cores' share (the 240-step bench session, gl: 39.9 s
    # synchronous, 45.2 pipelined; PyBullet's 65.5)
    small = replace(twin_cfg, camera=replace(twin_cfg.camera, width_px=SMALL, height_px=SMALL, frame_latency_steps=0))
    twin = Twin(phantom, small)
    # closed (quietly) as the worker exits: left to the interpreter, EGL says goodbye on
    # stdout, into the middle of `compare --json`
    mp.util.Finalize(twin, twin.close, exitpriority=10)
    _WORKER.update(twin=twin, s=s, ticks=ticks, lags=lags, real=real_by_tick, sim=Similarity(s.fov_mask))


def _score(task: tuple[float, float, int]) -> np.ndarray:
    """Mean SSIM per latency candidate for one (axial, bending) scale pair, over the
    compared steps before `steps`."""
    axial, bend, steps = task
    w = _WORKER
    ticks = [t for t in w["ticks"] if t + w["lags"][-1] < steps]
    frames = drive_ticks(w["twin"], w["s"], Drive(0.0, axial, bend), set(ticks), 0)["tick_frames"]
    out = []
    for lag in w["lags"]:
        vals = [w["sim"](g, frames[t]) for t in ticks for g in w["real"].get(t + lag, ())]
        out.append(np.mean(vals) if vals else -1.0)
    return np.array(out)


def first_motion_tick(s: RealSession) -> int:
    """The control step of the last command before the motors' targets first change (0: they
    never do): an operator may hold still a while before driving, and those steps tell the
    search nothing."""
    moved = np.flatnonzero(np.any(s.motors != s.motors[0], axis=1))
    return max(0, int(np.floor(s.command_t[moved[0] - 1] * s.control_hz))) if len(moved) else 0


def estimate(phantom: str, twin_cfg, s: RealSession, cfg: SearchConfig = SearchConfig(),
             progress: bool = False) -> dict:
    """The drive (latency_ms, axial_scale, bend_scale) with the highest mean SSIM, its
    score, the score of the twin's own drive (no latency, scales 1; `score_ssim_nominal`),
    both over the window, and the number of replays it took. `twin_cfg`: the twin to replay
    in (nominal, or calibrated)."""
    k_of_frame, n = frame_ticks(s)
    n = min(n, first_motion_tick(s) + cfg.window_steps)
    step_ms = 1e3 / s.control_hz
    lags = np.arange(0, min(int(cfg.max_latency_ms / step_ms + 1e-9), n // 2) + 1)
    ticks = list(range(0, n - int(lags[-1]), cfg.frame_stride))
    real_by_tick: dict[int, list[np.ndarray]] = {}
    for r, k in enumerate(k_of_frame):
        if 0 <= k < n:
            real_by_tick.setdefault(int(k), []).append(small_grey(s.frames[r]))
    if not ticks or len(real_by_tick) < 2:
        raise SessionError(f"the session is too short to search: {n} control steps, {len(s.camera_t)} frames")
    args = (phantom, twin_cfg, replace(s, frames=s.frames[:0]), ticks, lags, real_by_tick)   # workers need no frames
    workers = cfg.workers or max(1, min(2, os.cpu_count() or 1))
    # not mp.Pool: its daemonic workers cannot start a twin's render process (the gl renderer)
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_init,
                               initargs=args) if workers > 1 else None
    if pool is None:
        _init(*args)
    cache: dict[tuple[float, float, int], np.ndarray] = {}
    bar = tqdm(desc="calibration search", unit="replay", disable=not progress)

    def run(cands: list[tuple[float, float, int]]) -> tuple[float, float]:
        todo = [c for c in cands if c not in cache]
        cache.update(zip(todo, pool.map(_score, todo) if pool else map(_score, todo)))
        bar.update(len(todo))
        return max(cands, key=lambda c: cache[c].max())[:2]     # the first of equals, as the grid runs

    def coordinate(grids: tuple[list[float], list[float]], best: tuple[float, float], steps: int):
        for _ in range(cfg.max_passes):
            before = best
            best = run([(v, best[1], steps) for v in grids[0]])
            best = run([(best[0], v, steps) for v in grids[1]])
            if best == before:
                break
        return best

    def around(grid: list[float], v: float, span: int) -> list[float]:
        i = grid.index(min(grid, key=lambda g: abs(g - v)))
        return grid[max(0, i - span):i + span + 1]

    fine = [float(v) for v in cfg.scales]
    mid, coarse = fine[::cfg.coarse_every], fine[::2 * cfg.coarse_every]
    prefix = min(n, max(cfg.coarse_min_steps, n // 3))
    try:
        best = run([(a, b, prefix) for a in coarse for b in coarse])          # both scales at once, coarsely
        best = coordinate(tuple(around(mid, v, 2) for v in best), best, prefix)
        best = coordinate(tuple(around(fine, v, cfg.refine_span) for v in best), best, n)
        run([(1.0, 1.0, n)])        # the twin's own drive, to say how much the fit gained
    finally:
        bar.close()
        if pool:
            pool.shutdown()
        else:
            _WORKER.pop("twin").close()
        _WORKER.clear()
    scores = cache[(*best, n)]
    return {"latency_ms": float(lags[int(scores.argmax())] * step_ms), "axial_scale": best[0], "bend_scale": best[1],
            "score_ssim": float(scores.max()), "score_ssim_nominal": float(cache[(1.0, 1.0, n)][0]),
            "replays": len(cache), "window_steps": n}


def latency_on_whole(s: RealSession, real_grey: dict[int, np.ndarray], twin_grey: dict[int, np.ndarray],
                     latency_ms: float, span: int = 2, row_stride: int = 3) -> dict:
    """The search's latency checked on the whole session, with no replay of its own:
    `twin_grey` (real row -> twin frame, as `small_grey`) are a replay of the whole session
    at `latency_ms`, `real_grey` the real frames alike; since a replay at latency l + d steps
    is that one d steps late (above), pairing the real frame of step t with its twin frame of
    step t - d scores latency l + d, for d within `span` steps either side, on every
    `row_stride`-th real frame. Returns the latency with the best mean SSIM and each
    candidate's score."""
    k_of_frame, _ = frame_ticks(s)
    step_ms = 1e3 / s.control_hz
    by_tick = {int(k_of_frame[r]): g for r, g in twin_grey.items()}
    sim = Similarity(s.fov_mask)
    rows = sorted(twin_grey)[::row_stride]
    scores = {}
    for d in range(-span, span + 1):
        lat = latency_ms + d * step_ms
        pairs = [(r, int(k_of_frame[r]) - d) for r in rows if int(k_of_frame[r]) - d in by_tick]
        if lat >= -1e-9 and pairs:
            scores[round(lat, 3)] = float(np.mean([sim.grey(real_grey[r], by_tick[k]) for r, k in pairs]))
    best = max(scores, key=scores.get)
    return {"latency_ms": best, "ssim_by_latency_ms": scores, "frames": len(rows)}
