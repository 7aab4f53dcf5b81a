"""`endolift-twin compare`: a real-robot session played through the twin, and where the
two part.

The twin starts at the session's start (insertion depth and bend from the file) and is
driven with the recorded motor targets at the recorded times: twin step k (from
k / hz) runs toward the last target sent at or before k / hz - latency (to the nearest half
step, for timestamp jitter; no command yet: hold), scaled by the axial and bending calibration factors (robot units -> twin units).
Each real frame is paired with the twin frame of its tick. Measured: per-frame image
similarity (SSIM of 120 px grey images), the lumen centre (centroid of the dark region
of the blurred image) in both frames, both inside the endoscope's field of view when the
session has a mask (`camera/fov_mask`; the twin's frame is masked the same way), loop timing (command and frame jitter, dropped
frames), and, by searching the twin over latency and scale, the command-to-motion
latency and the axial and bending scale that make the twin look most like the robot."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
from skimage.metrics import structural_similarity
from tqdm import tqdm

from teleop.errors import SessionError
from teleop.real.session import RealSession

SMALL = 120          # px, the size images are compared at


@dataclass(frozen=True)
class Drive:
    """How recorded targets become twin motion."""

    latency_ms: float = 0.0
    axial_scale: float = 1.0        # twin M1 units per robot M1 unit
    bend_scale: float = 1.0         # twin M3/M4 units per robot unit


@dataclass(frozen=True)
class SearchConfig:
    max_latency_ms: float = 400.0   # latency candidates: 0 .. this, one control step apart
    scales: tuple[float, ...] = tuple(np.round(np.arange(0.80, 1.201, 0.025), 3))
    frame_stride: int = 3           # compare every n-th frame while searching


def small_grey(rgb: np.ndarray) -> np.ndarray:
    g = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    return cv2.resize(g, (SMALL, SMALL), interpolation=cv2.INTER_AREA)


def small_mask(fov_mask: np.ndarray | None) -> np.ndarray | None:
    """The field of view at the size images are compared at (None: the whole frame)."""
    if fov_mask is None:
        return None
    return cv2.resize(fov_mask.astype(np.float32), (SMALL, SMALL), interpolation=cv2.INTER_AREA) > 0.99


def lumen_center(rgb: np.ndarray, fov_mask: np.ndarray | None = None) -> np.ndarray:
    """[x, y] in pixels of the full frame: the centroid of the dark region (the lumen),
    the blurred pixels below 30 % of the way from the darkest to the median, inside the
    endoscope's field of view (the black outside it is no lumen)."""
    g = cv2.GaussianBlur(small_grey(rgb).astype(np.float32), (9, 9), 0)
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


def _ticks(s: RealSession) -> tuple[np.ndarray, int]:
    """Twin step whose end each real frame shows (-1: the start), and the step count."""
    k = np.round(s.camera_t * s.control_hz).astype(int) - 1
    return k, int(k.max()) + 1


def replay(twin, s: RealSession, drive: Drive, frame_rows: np.ndarray | None = None) -> dict:
    """Drive the twin through the session; returns per-step achieved depth/bend and
    commanded targets, and the twin frames of `frame_rows` (all real frames if None)."""
    hz = s.control_hz
    k_of_frame, n = _ticks(s)
    rows = np.arange(len(s.camera_t)) if frame_rows is None else frame_rows
    want: dict[int, list[int]] = {}
    for r in rows:
        want.setdefault(int(k_of_frame[r]), []).append(int(r))
    scale = np.array([drive.axial_scale, drive.axial_scale, drive.bend_scale, drive.bend_scale])
    obs = twin.reset(seed=0, options={"depth_mm": s.start_depth_mm, "bend_deg": tuple(s.start_bend_deg)})
    frames = {r: obs.rgb for r in want.get(-1, [])}
    start = twin.motors.copy()
    eff_t = np.arange(n) / hz - drive.latency_ms / 1e3 + 0.5 / hz        # half a step for timestamp jitter
    idx = np.searchsorted(s.command_t, eff_t, side="right") - 1
    depth, bend, target = np.zeros(n), np.zeros((n, 2)), np.zeros((n, 4))
    for k in range(n):
        tgt = start if idx[k] < 0 else s.motors[idx[k]] * scale
        m = twin.motors
        obs = twin.step([tgt[0] - m[0], tgt[3] - m[3], tgt[2] - m[2]], render=k in want)
        depth[k], bend[k], target[k] = obs.depth_mm, obs.bend_deg, tgt
        for r in want.get(k, []):
            frames[r] = obs.rgb
    return {"depth_mm": depth, "bend_deg": bend, "target": target, "frames": frames, "steps": n}


def ssim_scores(s: RealSession, twin_frames: dict[int, np.ndarray], real_grey: dict | None = None) -> np.ndarray:
    """Per paired frame, in row order; `real_grey` (row -> small_grey) spares recomputing
    the real side when one session is scored against many replays."""
    grey = real_grey or {r: small_grey(s.frames[r]) for r in twin_frames}
    inside = small_mask(s.fov_mask)
    if inside is None:
        return np.array([structural_similarity(grey[r], small_grey(twin_frames[r]), data_range=255)
                         for r in sorted(twin_frames)])
    out = []                # the mean of the SSIM map over the field of view only
    for r in sorted(twin_frames):
        _, full = structural_similarity(grey[r], small_grey(masked(twin_frames[r], s.fov_mask)), data_range=255,
                                        full=True)
        out.append(full[inside].mean())
    return np.array(out)


def frame_scores(s: RealSession, twin_frames: dict[int, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    rows = sorted(twin_frames)
    ssim = ssim_scores(s, twin_frames)
    lumen = np.array([np.linalg.norm(lumen_center(s.frames[r], s.fov_mask) - lumen_center(twin_frames[r], s.fov_mask))
                      for r in rows])
    return ssim, lumen


def estimate(twin, s: RealSession, cfg: SearchConfig, progress: bool = False) -> dict:
    """Coordinate search: latency at unit scale, axial scale, bending scale, latency again;
    the score is the mean SSIM over every `frame_stride`-th frame."""
    rows = np.arange(0, len(s.camera_t), cfg.frame_stride)
    lat_grid = np.arange(0.0, cfg.max_latency_ms + 1e-9, 1e3 / s.control_hz)
    cache: dict[Drive, float] = {}
    real_grey = {int(r): small_grey(s.frames[r]) for r in rows}
    bar = tqdm(desc="calibration search", unit="replay", disable=not progress)

    def score(d: Drive) -> float:
        if d not in cache:
            cache[d] = float(ssim_scores(s, replay(twin, s, d, rows)["frames"], real_grey).mean())
            bar.update(1)
        return cache[d]

    best = Drive()
    for field_name, grid in (("latency_ms", lat_grid), ("axial_scale", cfg.scales), ("bend_scale", cfg.scales),
                             ("latency_ms", lat_grid)):
        cands = [Drive(**{**asdict(best), field_name: float(v)}) for v in grid]
        best = max(cands, key=score)
    bar.close()
    return {**asdict(best), "score_ssim": cache[best], "replays": len(cache)}


def compare(s: RealSession, out_dir: str | Path, phantom: str | None = None, drive: Drive = Drive(),
            search: SearchConfig | None = SearchConfig(), video: bool = True, progress: bool = True) -> dict:
    from twin.sim import Twin

    name = phantom or s.phantom
    if not name:
        raise SessionError("the session names no phantom; pass --phantom NAME")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    with Twin(name) as twin:
        scope = twin.cfg.scope            # nominal, or calibrated (--calibration)
        rep = replay(twin, s, drive)
        ssim, lumen = frame_scores(s, rep["frames"])
        est = estimate(twin, s, search, progress) if search is not None else None
        if est is not None:         # how alike the two look at the fitted drive, on every frame
            fit_ssim, fit_lumen = frame_scores(s, replay(twin, s, Drive(est["latency_ms"], est["axial_scale"],
                                                                        est["bend_scale"]))["frames"])
            est["fitted"] = {"ssim_mean": float(fit_ssim.mean()), "lumen_center_error_px": float(np.median(fit_lumen))}
    report = {"phantom": name, "frames_compared": int(len(ssim)), "drive": asdict(drive),
              "ssim_mean": float(ssim.mean()), "ssim_min": float(ssim.min()),
              "lumen_center_error_px": float(np.median(lumen)), "lumen_center_error_px_p90": float(np.percentile(lumen, 90)),
              "timing": timing(s), "notes": s.notes,
              "estimated_latency_ms": est["latency_ms"] if est else None,
              "axial_scale": est["axial_scale"] if est else None,
              "bend_scale": est["bend_scale"] if est else None, "search": est}
    report["plot"] = str(axis_plot(s, rep, ssim, lumen, scope, out / "axes.png"))
    if video:
        report["video"] = str(side_by_side(s, rep["frames"], ssim, out / "compare.mp4", progress))
    (out / "compare.json").write_text(json.dumps(report, indent=2))
    report["html"] = str(html_report(report, out / "compare.html"))
    return report


def axis_plot(s: RealSession, rep: dict, ssim: np.ndarray, lumen: np.ndarray, sc, out: Path) -> Path:
    """sc: the twin's ScopeConfig (motor units -> mm and degrees)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = (np.arange(rep["steps"]) + 1) / s.control_hz
    tgt = rep["target"]
    fig, ax = plt.subplots(4, 1, figsize=(10, 9), sharex=True)
    ax[0].plot(t, -tgt[:, 0] * sc.mm_per_unit, "k--", lw=1, label="commanded")
    ax[0].plot(t, rep["depth_mm"], "tab:blue", label="twin achieved")
    ax[0].set_ylabel("depth (mm)")
    for i, (name, col) in enumerate((("up/down", 3), ("left/right", 2))):
        ax[i + 1].plot(t, tgt[:, col] * sc.deg_per_unit, "k--", lw=1, label="commanded")
        ax[i + 1].plot(t, rep["bend_deg"][:, i], "tab:orange", label="twin achieved")
        ax[i + 1].set_ylabel(f"bend {name} (deg)")
    ax[0].legend(fontsize=8)
    ft = s.camera_t[sorted(rep["frames"])]
    ax[3].plot(ft, ssim, "tab:green", label="SSIM real vs twin")
    ax[3].set_ylabel("SSIM")
    ax[3].set_ylim(0, 1.02)
    ax3 = ax[3].twinx()
    ax3.plot(ft, lumen, "tab:red", lw=0.8)
    ax3.set_ylabel("lumen centre error (px)", color="tab:red")
    ax[-1].set_xlabel("session time (s)")
    fig.suptitle("recorded motor targets driving the twin: commanded vs achieved, and where real and twin part")
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def side_by_side(s: RealSession, twin_frames: dict, ssim: np.ndarray, out: Path, progress: bool) -> Path:
    rows = sorted(twin_frames)
    h, w = s.frames.shape[1:3]
    vw = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), s.control_hz, (2 * w, h + 60))
    idx = np.searchsorted(s.command_t, s.camera_t, side="right") - 1
    try:
        for j, r in enumerate(tqdm(rows, desc="compare video", unit="frame", disable=not progress)):
            canvas = np.zeros((h + 60, 2 * w, 3), np.uint8)
            canvas[:h, :w] = cv2.cvtColor(np.asarray(s.frames[r]), cv2.COLOR_RGB2BGR)
            canvas[:h, w:] = cv2.cvtColor(masked(twin_frames[r], s.fov_mask), cv2.COLOR_RGB2BGR)
            c = max(idx[r], 0)
            m = s.motors[c]
            cv2.putText(canvas, "REAL", (10, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
            cv2.putText(canvas, "TWIN", (w + 10, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
            lines = [f"t {s.camera_t[r]:6.2f} s  {s.instruction[c] or '-'}  SSIM {ssim[j]:.2f}",
                     f"M1 {m[0]:+8.0f}  M2 {m[1]:+8.0f}  M3 {m[2]:+8.0f}  M4 {m[3]:+8.0f}"]
            for k, text in enumerate(lines):
                cv2.putText(canvas, text, (10, h + 22 + 24 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (230, 230, 230), 1,
                            cv2.LINE_AA)
            vw.write(canvas)
    finally:
        vw.release()
    return out


def html_report(report: dict, out: Path) -> Path:
    t = report["timing"]
    rows = [("frames compared", report["frames_compared"]),
            ("SSIM mean / min", f"{report['ssim_mean']:.3f} / {report['ssim_min']:.3f}"),
            ("lumen centre error (median / p90)",
             f"{report['lumen_center_error_px']:.1f} / {report['lumen_center_error_px_p90']:.1f} px"),
            ("estimated latency", report["estimated_latency_ms"]), ("axial scale", report["axial_scale"]),
            ("bending scale", report["bend_scale"])]
    if report["search"]:
        fit = report["search"]["fitted"]
        rows.append(("at the fitted drive: SSIM mean / lumen centre error (median)",
                     f"{fit['ssim_mean']:.3f} / {fit['lumen_center_error_px']:.1f} px"))
    rows += [("command jitter", f"{t['command_jitter_ms']:.1f} ms"), ("dropped frames", t["dropped_frames"])]
    rows += [("note", n) for n in report["notes"]]
    table = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in rows)
    out.write_text(f"<html><head><meta charset='utf-8'><title>compare</title></head><body>"
                   f"<h1>Real session vs twin ({report['phantom']})</h1><table border=1>{table}</table>"
                   f"<h2>Commanded vs achieved</h2><img src='{Path(report['plot']).name}' width=900>"
                   + (f"<p>Side-by-side video: <a href='{Path(report['video']).name}'>compare.mp4</a></p>"
                      if "video" in report else "") + "</body></html>")
    return out
