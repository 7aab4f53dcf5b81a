"""`endolift-twin compare`: a real-robot session played through the twin (drive.py), and
where the two part: side-by-side video, commanded-vs-achieved plot, similarity, lumen
centre, timing, and, by searching the twin (search.py), the command-to-motion latency and
the axial and bending scale that make the twin look most like the robot."""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from queue import Full

import cv2
import numpy as np

from teleop.errors import SessionError
from teleop.real.drive import Drive, Similarity, features, frame_ticks, masked, pair_scores, replay, timing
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


def compare(s: RealSession, out_dir: str | Path, phantom: str | None = None, drive: Drive = Drive(),
            search: SearchConfig | None = SearchConfig(), video: bool = True, progress: bool = True) -> dict:
    """One replay of the whole session: at `drive` without a search, at the drive the search
    fits with one (the robot's latency and scales accounted for, what is left is the twin's);
    then the given drive's similarity is the search window's (`search.score_ssim_nominal`),
    as `calibrate` reports it, since a second replay of a five-minute session costs minutes."""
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
    shown = drive if est is None else Drive(est["latency_ms"], est["axial_scale"], est["bend_scale"])
    # the pass over the real frames (scores and video) in a process of its own, fed the twin's
    # frames as the replay makes them: it is about a third of the CPU a five-minute session costs
    ctx = mp.get_context("spawn")
    twin_frames = ctx.Queue(maxsize=32)     # 480x480 RGB frames, 0.7 MB each: the replay waits for the pass
    with ProcessPoolExecutor(1, mp_context=ctx, initializer=_drawer, initargs=(twin_frames,)) as pool:
        drawn = pool.submit(score_and_draw, s, out / "compare.mp4" if video else None)
        try:
            with Twin(name, cfg) as twin:
                rep = replay(twin, s, shown, keep=lambda rgb: _feed(twin_frames, rgb, drawn),
                             progress="compare replay" if progress else None)
        finally:
            _feed(twin_frames, None, drawn)     # the end, also of a replay that failed
        clock.lap("replay")
        real, twin_features, ssim, lumen = drawn.result()
    clock.lap("scores_and_video")           # what the pass took beyond the replay
    if est is not None:
        # the search saw a window; the latency, checked on the whole session from the same replay
        est["whole_session"] = latency_on_whole(s, {r: g for r, (g, _) in real.items()},
                                               {r: g for r, (g, _) in twin_features.items()}, est["latency_ms"])
        est["latency_ms_window"] = est["latency_ms"]
        est["latency_ms"] = est["whole_session"]["latency_ms"]
    clock.lap("whole_session")
    report = {"phantom": name, "frames_compared": int(len(ssim)), "drive": asdict(shown),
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


_TWIN_FRAMES: list = []      # the pass's process: the queue the replay sends the twin's frames on


def _drawer(queue) -> None:
    silence_stdout()
    _TWIN_FRAMES.append(queue)


def _feed(queue, frame: np.ndarray | None, drawn) -> None:
    """`frame` on to the pass (`drawn`: its future) once the queue has room, unless the pass has
    stopped (then its error is raised, or, at the end, nothing is sent)."""
    while not drawn.done():
        try:
            return queue.put(frame, timeout=1.0)
        except Full:
            pass
    if frame is not None:
        drawn.result()
        raise SessionError("the pass over the real frames ended before the replay")


def score_and_draw(s: RealSession, video: Path | None) -> tuple[dict, dict, np.ndarray, np.ndarray]:
    """One pass over the real frames, each read from the file once (a five-minute
    session's gzip frames take about 4 ms each to read): the `features` of each and of the
    twin frame of its tick (row -> features, both), their SSIM and lumen centre error in row
    order, and, given a path, the side-by-side video, the twin's frame masked as the
    endoscope's. Runs in `_drawer`'s process: the twin's RGB frames come on its queue as the
    replay makes them, one per tick a real frame shows, in step order (`frame_ticks`), then
    None."""
    queue = _TWIN_FRAMES[0]
    k_of_frame, _ = frame_ticks(s)
    sim = Similarity(s.fov_mask)
    n = len(s.camera_t)
    real, twin, ssim, lumen = {}, {}, np.zeros(n), np.zeros(n)
    h, w = s.frames.shape[1:3]
    vw = None if video is None else cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), s.control_hz,
                                                    (2 * w, h + 60))
    idx = np.searchsorted(s.command_t, s.camera_t, side="right") - 1
    tick, twin_rgb, twin_f = None, None, None
    try:
        for r in range(n):
            if k_of_frame[r] != tick:       # the next rendered tick's frame
                tick, twin_rgb = k_of_frame[r], queue.get()
                if twin_rgb is None:
                    raise SessionError(f"the replay ended before the tick of real frame {r}")
                twin_f = features(twin_rgb, s.fov_mask)
            rgb = np.asarray(s.frames[r])
            real[r], twin[r] = features(rgb, s.fov_mask), twin_f
            ssim[r], lumen[r] = pair_scores(sim, real[r], twin_f)
            if vw is None:
                continue
            canvas = np.zeros((h + 60, 2 * w, 3), np.uint8)
            canvas[:h, :w] = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            canvas[:h, w:] = cv2.cvtColor(masked(twin_rgb, s.fov_mask), cv2.COLOR_RGB2BGR)
            c = max(idx[r], 0)
            m = s.motors[c]
            cv2.putText(canvas, "REAL", (10, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
            cv2.putText(canvas, "TWIN", (w + 10, 26), cv2.FONT_HERSHEY_SIMPLEX, 0.8, (255, 255, 255), 2, cv2.LINE_AA)
            lines = [f"t {s.camera_t[r]:6.2f} s  {s.instruction[c] or '-'}  SSIM {ssim[r]:.2f}",
                     f"M1 {m[0]:+8.0f}  M2 {m[1]:+8.0f}  M3 {m[2]:+8.0f}  M4 {m[3]:+8.0f}"]
            for k, text in enumerate(lines):
                cv2.putText(canvas, text, (10, h + 22 + 24 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (230, 230, 230), 1,
                            cv2.LINE_AA)
            vw.write(canvas)
    finally:
        if vw is not None:
            vw.release()
    return real, twin, ssim, lumen


def html_report(report: dict, out: Path) -> Path:
    t = report["timing"]
    rows = [("frames compared", report["frames_compared"]),
            ("SSIM mean / min", f"{report['ssim_mean']:.3f} / {report['ssim_min']:.3f}"),
            ("lumen centre error (median / p90)",
             f"{report['lumen_center_error_px']:.1f} / {report['lumen_center_error_px_p90']:.1f} px"),
            ("replayed at", ", ".join(f"{k} {v:g}" for k, v in report["drive"].items())),
            ("estimated latency", report["estimated_latency_ms"]), ("axial scale", report["axial_scale"]),
            ("bending scale", report["bend_scale"])]
    if report["search"]:
        est = report["search"]
        rows.append(("over the search window: SSIM at the twin's own drive / at the fitted one",
                     f"{est['score_ssim_nominal']:.3f} / {est['score_ssim']:.3f}"))
    rows += [("command jitter", f"{t['command_jitter_ms']:.1f} ms"), ("dropped frames", t["dropped_frames"])]
    rows += [("note", n) for n in report["notes"]]
    table = "".join(f"<tr><td>{k}</td><td>{v}</td></tr>" for k, v in rows)
    out.write_text(f"<html><head><meta charset='utf-8'><title>compare</title></head><body>"
                   f"<h1>Real session vs twin ({report['phantom']})</h1><table border=1>{table}</table>"
                   f"<h2>Commanded vs achieved</h2><img src='{Path(report['plot']).name}' width=900>"
                   + (f"<p>Side-by-side video: <a href='{Path(report['video']).name}'>compare.mp4</a></p>"
                      if "video" in report else "") + "</body></html>")
    return out
