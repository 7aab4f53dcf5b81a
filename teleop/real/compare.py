"""`endolift-twin compare`: a real-robot session played through the twin (drive.py), and
where the two part: side-by-side video, commanded-vs-achieved plot, similarity, lumen
centre, timing, and, by searching the twin (search.py), the command-to-motion latency and
the axial and bending scale that make the twin look most like the robot."""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from contextlib import ExitStack
from dataclasses import asdict, replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from teleop.errors import SessionError
from teleop.real.drive import Drive, Similarity, feature_scores, features, masked, pair_scores, replay, timing
from teleop.real.search import SearchConfig, estimate, latency_on_whole
from teleop.real.session import RealSession
from twin.calibration import default_config
from twin.config import COMPARE_RENDER
from twin.processes import silence_stdout


class Stopwatch:
    """Wall seconds per stage, for the report: a long session's cost is its replays'."""

    def __init__(self):
        self.t, self.laps = time.perf_counter(), {}

    def lap(self, name: str) -> None:
        now = time.perf_counter()
        self.laps[name] = round(now - self.t, 1)
        self.t = now


def _fitted_features(phantom: str, twin_cfg, s: RealSession, drive: Drive) -> dict:
    """The replay at the fitted drive, in a process of its own beside the one at the given
    drive: only what its scores read of each frame comes back (`features`)."""
    from twin.sim import Twin

    with Twin(phantom, twin_cfg) as twin:
        return replay(twin, s, drive, keep=lambda rgb: features(rgb, s.fov_mask))["frames"]


def compare(s: RealSession, out_dir: str | Path, phantom: str | None = None, drive: Drive = Drive(),
            search: SearchConfig | None = SearchConfig(), video: bool = True, progress: bool = True) -> dict:
    from twin.sim import Twin

    name = phantom or s.phantom
    if not name:
        raise SessionError("the session names no phantom; pass --phantom NAME")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    clock = Stopwatch()
    cfg = COMPARE_RENDER.applied(default_config())     # nominal, or calibrated (--calibration)
    est = estimate(name, cfg, s, search, progress) if search is not None else None
    clock.lap("search")
    with ExitStack() as stack:
        if est is not None:         # how alike the two look at the fitted drive, on every frame
            fit_drive = Drive(est["latency_ms"], est["axial_scale"], est["bend_scale"])
            pool = stack.enter_context(ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"),
                                                           initializer=silence_stdout))
            fitted = pool.submit(_fitted_features, name, cfg, replace(s, frames=s.frames[:0]), fit_drive)
        with Twin(name, cfg) as twin:
            # one bar for both replays: the fitted one keeps pace in its process
            rep = replay(twin, s, drive, keep=lambda rgb: (features(rgb, s.fov_mask),
                                                           _video_frame(rgb, s.fov_mask) if video else None),
                         progress="compare replays" if progress else None)
        clock.lap("replay")         # the one at the given drive; the fitted one runs on beside
        real, ssim, lumen = score_and_draw(s, {r: f for r, (f, _) in rep["frames"].items()},
                                           {r: jpeg for r, (_, jpeg) in rep["frames"].items()} if video else None,
                                           out / "compare.mp4", progress)
        clock.lap("scores_and_video")
        if est is not None:
            fit = fitted.result()
            fit_ssim, fit_lumen = feature_scores(real, fit, s.fov_mask)
            est["fitted"] = {"ssim_mean": float(fit_ssim.mean()), "lumen_center_error_px": float(np.median(fit_lumen))}
            # the search saw a window; the latency, checked on the whole session from the same replay
            est["whole_session"] = latency_on_whole(s, {r: g for r, (g, _) in real.items()},
                                                   {r: g for r, (g, _) in fit.items()}, est["latency_ms"])
            est["latency_ms_window"] = est["latency_ms"]
            est["latency_ms"] = est["whole_session"]["latency_ms"]
    clock.lap("fitted")             # what the fitted drive's replay took beyond the given drive's, and its scores
    report = {"phantom": name, "frames_compared": int(len(ssim)), "drive": asdict(drive),
              "ssim_mean": float(ssim.mean()), "ssim_min": float(ssim.min()),
              "lumen_center_error_px": float(np.median(lumen)), "lumen_center_error_px_p90": float(np.percentile(lumen, 90)),
              "timing": timing(s), "notes": s.notes,
              "estimated_latency_ms": est["latency_ms"] if est else None,
              "axial_scale": est["axial_scale"] if est else None,
              "bend_scale": est["bend_scale"] if est else None, "search": est}
    report["plot"] = str(axis_plot(s, rep, ssim, lumen, cfg.scope, out / "axes.png"))
    if video:
        report["video"] = str(out / "compare.mp4")
    clock.lap("plot")
    report["wall_s"] = clock.laps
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


def _video_frame(rgb: np.ndarray, fov_mask: np.ndarray | None) -> np.ndarray:
    """The twin's frame for the video, masked as the real one, as a JPEG (quality 95, under
    the video's own mp4v loss): a five-minute session's twin frames are 4 GB raw."""
    return cv2.imencode(".jpg", cv2.cvtColor(masked(rgb, fov_mask), cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_JPEG_QUALITY, 95])[1]


def score_and_draw(s: RealSession, twin: dict, twin_jpegs: dict | None, out: Path,
                   progress: bool) -> tuple[dict, np.ndarray, np.ndarray]:
    """One pass over the real frames, each read from the file once (a five-minute
    session's gzip frames take about 4 ms each to read): their `features`, the SSIM and
    lumen centre error against the twin's (`twin`: row -> `features`) in row order, and,
    given the twin's frames (`twin_jpegs`: row -> `_video_frame`), the side-by-side video."""
    rows = sorted(twin)
    sim = Similarity(s.fov_mask)
    real, ssim, lumen = {}, np.zeros(len(rows)), np.zeros(len(rows))
    h, w = s.frames.shape[1:3]
    vw = None if twin_jpegs is None else cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), s.control_hz,
                                                         (2 * w, h + 60))
    idx = np.searchsorted(s.command_t, s.camera_t, side="right") - 1
    try:
        for j, r in enumerate(tqdm(rows, desc="compare scores" + (" and video" if vw else ""), unit="frame",
                                   disable=not progress)):
            rgb = np.asarray(s.frames[r])
            real[r] = features(rgb, s.fov_mask)
            ssim[j], lumen[j] = pair_scores(sim, real[r], twin[r])
            if vw is None:
                continue
            canvas = np.zeros((h + 60, 2 * w, 3), np.uint8)
            canvas[:h, :w] = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            canvas[:h, w:] = cv2.imdecode(twin_jpegs[r], cv2.IMREAD_COLOR)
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
        if vw is not None:
            vw.release()
    return real, ssim, lumen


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
