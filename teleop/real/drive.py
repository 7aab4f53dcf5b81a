"""The twin driven by a real session's recorded commands, and how alike the two look.

The twin starts at the session's start (insertion depth and bend from the file) and is
driven with the recorded motor targets at the recorded times: twin step k (from
k / hz) runs toward the last target sent at or before k / hz - latency (to the nearest half
step, for timestamp jitter; no command yet: hold), scaled by the axial and bending
calibration factors (robot units -> twin units). Each real frame is paired with the twin
frame of its tick. Measured per frame: image similarity (SSIM of 120 px grey images) and
the lumen centre (centroid of the dark region of the blurred image) in both frames, both
inside the endoscope's field of view when the session has a mask (`camera/fov_mask`; the
twin's frame is masked the same way); and the loop's timing (command and frame jitter,
dropped frames)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from skimage.metrics import structural_similarity
from tqdm import tqdm

from teleop.real.session import RealSession

SMALL = 120          # px, the size images are compared at


@dataclass(frozen=True)
class Drive:
    """How recorded targets become twin motion."""

    latency_ms: float = 0.0
    axial_scale: float = 1.0        # twin M1 units per robot M1 unit
    bend_scale: float = 1.0         # twin M3/M4 units per robot unit


def small_grey(rgb: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    return cv2.resize(g, (SMALL, SMALL), interpolation=cv2.INTER_AREA)


def small_mask(fov_mask: np.ndarray | None) -> np.ndarray | None:
    """The field of view at the size images are compared at (None: the whole frame)."""
    if fov_mask is None:
        return None
    return cv2.resize(fov_mask.astype(np.float32), (SMALL, SMALL), interpolation=cv2.INTER_AREA) > 0.99


def lumen_center(rgb: np.ndarray, fov_mask: np.ndarray | None = None, grey: np.ndarray | None = None) -> np.ndarray:
    """[x, y] in pixels of the full frame: the centroid of the dark region (the lumen),
    the blurred pixels below 30 % of the way from the darkest to the median, inside the
    endoscope's field of view (the black outside it is no lumen). `grey`: the frame's
    `small_grey`, when the caller has it already."""
    g = cv2.GaussianBlur((small_grey(rgb) if grey is None else grey).astype(np.float32), (9, 9), 0)
    inside = np.ones_like(g, bool) if fov_mask is None else small_mask(fov_mask)
    lo = g[inside].min()
    ys, xs = np.nonzero(inside & (g <= lo + 0.3 * (np.median(g[inside]) - lo)))
    return np.array([xs.mean(), ys.mean()]) * rgb.shape[1] / SMALL


def masked(rgb: np.ndarray, fov_mask: np.ndarray | None) -> np.ndarray:
    """The twin's frame as the session's endoscope would show it: black outside its field of view."""
    return rgb if fov_mask is None else np.where(fov_mask[..., None], rgb, 0).astype(np.uint8)


def timing(s: RealSession) -> dict:
    hz = s.control_hz
    dc, df = np.diff(s.command_t), np.diff(s.camera_t)
    dropped = int(np.clip(np.round(df * hz) - 1, 0, None).sum()) if len(df) else 0
    return {"commands": len(s.command_t), "frames": len(s.camera_t),
            "command_jitter_ms": float(1e3 * np.std(dc - 1 / hz)) if len(dc) else 0.0,
            "command_max_gap_ms": float(1e3 * dc.max()) if len(dc) else 0.0,
            "frame_jitter_ms": float(1e3 * np.std(df - np.round(df * hz) / hz)) if len(df) else 0.0,
            "dropped_frames": dropped}


def frame_ticks(s: RealSession) -> tuple[np.ndarray, int]:
    """Twin step whose end each real frame shows (-1: the start), and the step count."""
    k = np.round(s.camera_t * s.control_hz).astype(int) - 1
    return k, int(k.max()) + 1


def replay(twin, s: RealSession, drive: Drive, frame_rows: np.ndarray | None = None, keep=None,
           progress: str | None = None) -> dict:
    """Drive the twin through the session; returns per-step achieved depth/bend and
    commanded targets, and the twin frames of `frame_rows` (all real frames if None; given
    rows, the drive stops at the last of their ticks); `keep(frame)`: what to keep of each
    frame instead of the frame (`features`: a five-minute session's frames are 4 GB);
    `progress`: a bar of the steps, with this caption."""
    k_of_frame, n = frame_ticks(s)
    rows = np.arange(len(s.camera_t)) if frame_rows is None else frame_rows
    rep = drive_ticks(twin, s, drive, {int(k_of_frame[r]) for r in rows}, None if frame_rows is None else 0, keep,
                      progress)
    tick_frames = rep.pop("tick_frames")
    rep["frames"] = {int(r): tick_frames[int(k_of_frame[r])] for r in rows}
    return rep


def drive_ticks(twin, s: RealSession, drive: Drive, render: set[int], steps: int | None = None, keep=None,
                progress: str | None = None) -> dict:
    """The drive behind `replay`: the twin frames at the end of the steps in `render`
    (-1: the start), as `tick_frames`; `steps` steps (None: the session's; 0: up to the
    last rendered)."""
    hz = s.control_hz
    n = frame_ticks(s)[1] if steps is None else (steps or max(render) + 1)
    scale = np.array([drive.axial_scale, drive.axial_scale, drive.bend_scale, drive.bend_scale])
    obs = twin.reset(seed=0, options={"depth_mm": s.start_depth_mm, "bend_deg": tuple(s.start_bend_deg)})
    # a pipelined twin's step k + 1 brings the frame of step k (of the start at step 0), so
    # its last frame takes a step past the session's, whose motion is not reported
    late = twin.cfg.camera.frame_latency_steps
    keep = keep or (lambda rgb: rgb)
    frames = {-1: keep(obs.rgb)} if -1 in render and not late else {}
    start = twin.motors.copy()
    eff_t = np.arange(n) / hz - drive.latency_ms / 1e3 + 0.5 / hz        # half a step for timestamp jitter
    idx = np.searchsorted(s.command_t, eff_t, side="right") - 1
    depth, bend, target = np.zeros(n), np.zeros((n, 2)), np.zeros((n, 4))
    for k in tqdm(range(n + int(late and n - 1 in render)), desc=progress, unit="step", disable=progress is None):
        shows = k - late                            # the step whose end this step's frame shows
        if k == n:
            obs = twin.step([0, 0, 0], render=True)
        else:
            tgt = start if idx[k] < 0 else s.motors[idx[k]] * scale
            m = twin.motors
            obs = twin.step([tgt[0] - m[0], tgt[3] - m[3], tgt[2] - m[2]], render=shows in render)
            depth[k], bend[k], target[k] = obs.depth_mm, obs.bend_deg, tgt
        if shows in render:
            frames[shows] = keep(obs.rgb)
    return {"depth_mm": depth, "bend_deg": bend, "target": target, "tick_frames": frames, "steps": n}


class Similarity:
    """SSIM of a twin frame to a real one (as `small_grey`) inside the session's field of
    view: the twin's frame masked as the endoscope's at the compared size (so a twin
    rendered smaller is masked alike), the SSIM map averaged over the field of view only."""

    def __init__(self, fov_mask: np.ndarray | None):
        self.inside = small_mask(fov_mask)
        self.soft = None if fov_mask is None else cv2.resize(fov_mask.astype(np.float32), (SMALL, SMALL),
                                                             interpolation=cv2.INTER_AREA)

    def __call__(self, real_grey: np.ndarray, twin_rgb: np.ndarray) -> float:
        return self.grey(real_grey, small_grey(twin_rgb))

    def grey(self, real_grey: np.ndarray, twin_grey: np.ndarray) -> float:
        """The same for a twin frame already made grey and small (`small_grey`)."""
        if self.inside is None:
            return float(structural_similarity(real_grey, twin_grey, data_range=255))
        twin_grey = (twin_grey * self.soft).round().astype(np.uint8)
        _, full = structural_similarity(real_grey, twin_grey, data_range=255, full=True)
        return float(full[self.inside].mean())


def ssim_scores(s: RealSession, twin_grey: dict[int, np.ndarray]) -> np.ndarray:
    """Per paired frame (real row -> twin frame as `small_grey`, e.g. `replay(keep=small_grey)`),
    in row order."""
    sim = Similarity(s.fov_mask)
    return np.array([sim.grey(small_grey(s.frames[r]), twin_grey[r]) for r in sorted(twin_grey)])


def features(rgb: np.ndarray, fov_mask: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """What the scores read of a frame: its small grey image and its lumen centre."""
    g = small_grey(rgb)
    return g, lumen_center(rgb, fov_mask, g)


def pair_scores(sim: Similarity, real: tuple, twin: tuple) -> tuple[float, float]:
    """SSIM and lumen centre error (px) of one real frame's `features` against a twin frame's."""
    return sim.grey(real[0], twin[0]), float(np.linalg.norm(real[1] - twin[1]))
