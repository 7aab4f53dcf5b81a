"""A recorded session as an MP4: the tip view with a status strip (time, control source,
instruction and mode, the commanded action) and the latest event, read from the file
alone, so the same picture comes from any session, twin or real."""

from __future__ import annotations

import re
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from teleop.errors import SessionError
from teleop.sessions.reader import SessionReader
from twin.config import TaskConfig
from twin.tasks import axial_class

STRIP_H = 96
GREEN, AMBER, WHITE, GREY = (110, 210, 90), (60, 180, 250), (235, 235, 235), (160, 150, 140)   # BGR
EVENT_SHOW_S = 2.5
DEADBAND = TaskConfig().axial_deadband_units


def _event_text(e: dict) -> str:
    d = e["data"]
    kind = e["kind"]
    if kind == "instruction":
        return f"-> {d['instruction']} ({d.get('reason', '')})"
    if kind == "speech":
        return f"speech stage {d.get('stage', '?')}: {d.get('intent', '')} (conf {d.get('confidence', 0):.2f})"
    if kind == "monitor":
        return f"monitor alarm: {d.get('alarm', '')}"
    if kind in ("fault", "intervention", "note"):
        return f"{kind}: {d.get('message', '')}"
    return kind


def _ascii(text: str) -> str:
    """OpenCV's fonts draw ASCII only: other scripts (a Chinese utterance) show as [...]."""
    return re.sub(r"[^\x00-\x7f]+", "[...]", text)


def session_video(path: str | Path, out: str | Path, fps: float | None = None, progress: bool = True) -> Path:
    out = Path(out)
    with SessionReader(path) as r:
        if not r.has_frames:
            raise SessionError(f"{path} has no frames (recorded with --no-frames); nothing to draw a video from")
        n = r.num_steps
        hz = float(r.attrs.get("control_hz", 20.0))
        cols = {k: r.column(k) for k in ("timestamp", "source", "instruction", "mode", "action", "depth")}
        events = [e for e in r.events() if e["kind"] not in ("episode_start", "recording")]
        first = r.frame(0)
        h, w = first.shape[:2]
        out.parent.mkdir(parents=True, exist_ok=True)
        vw = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps or hz, (w, h + STRIP_H))
        if not vw.isOpened():
            raise SessionError(f"OpenCV cannot write {out} (mp4v)")
        shown: dict | None = None
        ev_i = 0
        try:
            for i in tqdm(range(n), desc="video", unit="frame", disable=not progress):
                while ev_i < len(events) and events[ev_i]["step"] <= i:
                    shown, ev_i = events[ev_i], ev_i + 1
                canvas = np.zeros((h + STRIP_H, w, 3), np.uint8)
                canvas[:h] = cv2.cvtColor(r.frame(i), cv2.COLOR_RGB2BGR)
                retract = cols["mode"][i] == "retract"
                color = AMBER if retract else GREEN
                cv2.rectangle(canvas, (0, 0), (w - 1, h - 1), color, 3)
                a = cols["action"][i]
                lines = [(f"t {cols['timestamp'][i]:6.2f} s  step {i}  source {cols['source'][i].upper()}"
                          f"  depth {cols['depth'][i]:5.1f} mm", WHITE),
                         (_ascii(cols["instruction"][i]).upper(), color),
                         (f"a_fwd {a[0]:+6.1f} ({axial_class(a[0], DEADBAND)})"
                          f"  ud {a[1]:+6.1f}  lr {a[2]:+6.1f}", WHITE)]
                if shown is not None and (i - shown["step"]) / hz < EVENT_SHOW_S:
                    lines.append((_ascii(_event_text(shown))[:70], GREY))
                for k, (text, c) in enumerate(lines):
                    cv2.putText(canvas, text, (8, h + 20 + 22 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5 if k != 1 else 0.6,
                                c, 1 if k != 1 else 2, cv2.LINE_AA)
                vw.write(canvas)
        finally:
            vw.release()
    return out
