"""Importing the layout many labs have: an MP4 of the tip camera plus a CSV of the host
loop, one row per tick:

    frame_time_s,command_time_s,M1,M2,M3,M4[,instruction][,source][,human_takeover]

`frame_time_s` is when the tick's frame was captured (empty: the frame was dropped, the
MP4 has no frame for that row); `command_time_s` when the motor targets M1..M4 were
sent (empty: no command this tick). The MP4's frames belong, in order, to the rows
with a frame time. A CSV cut mid-line or an MP4 shorter than its rows imports up to
where it breaks, with a note."""

from __future__ import annotations

import csv
from pathlib import Path

import cv2
import numpy as np

from teleop.errors import SessionError
from teleop.real.session import RealSession

REQUIRED = ("frame_time_s", "command_time_s", "M1", "M2", "M3", "M4")


def _float(x: str) -> float:
    return float(x) if x.strip() else np.nan


def import_mp4_csv(mp4: str | Path, table: str | Path, *, phantom: str = "", start_depth_mm: float = 0.0,
                   start_bend_deg=(0.0, 0.0), control_hz: float = 20.0, robot: str = "") -> RealSession:
    mp4, table = Path(mp4), Path(table)
    for p in (mp4, table):
        if not p.is_file():
            raise SessionError(f"{p} does not exist")
    notes = []
    with table.open(newline="") as fh:
        reader = csv.DictReader(fh)
        cols = reader.fieldnames or []
        missing = [c for c in REQUIRED if c not in cols]
        if missing:
            raise SessionError(f"{table} is not a host-loop CSV: missing column(s) {', '.join(missing)} "
                               f"(needs {', '.join(REQUIRED)})")
        rows = []
        for i, row in enumerate(reader):
            try:
                rows.append((_float(row["frame_time_s"]), _float(row["command_time_s"]),
                             [_float(row[f"M{k}"]) for k in range(1, 5)],
                             row.get("instruction") or "", row.get("source") or "real",
                             (row.get("human_takeover") or "0").strip().lower() in ("1", "true")))
            except (TypeError, ValueError, AttributeError):
                notes.append(f"{table}: row {i + 2} is incomplete or not numbers: imported the {len(rows)} rows before")
                break
    if not rows:
        raise SessionError(f"{table} has no rows")
    frame_t = np.array([r[0] for r in rows])
    cap = cv2.VideoCapture(str(mp4))
    if not cap.isOpened():
        raise SessionError(f"{mp4} cannot be read as a video")
    frames = []
    want = int(np.isfinite(frame_t).sum())
    while len(frames) < want:
        ok, bgr = cap.read()
        if not ok:
            break
        frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
    cap.release()
    if not frames:
        raise SessionError(f"{mp4} holds no frames")
    if len(frames) < want:
        notes.append(f"{mp4} ends after {len(frames)} of the {want} frames the CSV lists: imported up to there")
    cam_t = frame_t[np.isfinite(frame_t)][:len(frames)]
    cmd = [(r[1], r[2], r[3], r[4], r[5]) for r in rows if np.isfinite(r[1]) and np.all(np.isfinite(r[2]))]
    if not cmd:
        raise SessionError(f"{table} has no complete command (command_time_s with M1..M4)")
    return RealSession(cam_t, np.stack(frames), np.array([c[0] for c in cmd]), np.array([c[1] for c in cmd]),
                       np.array([c[2] for c in cmd]), np.array([c[3] for c in cmd]), np.array([c[4] for c in cmd]),
                       None, [], control_hz, phantom, start_depth_mm, tuple(start_bend_deg), robot, notes)


def export_mp4_csv(s: RealSession, mp4: str | Path, table: str | Path) -> tuple[Path, Path]:
    """The inverse: a session as the lab layout (frames on the command ticks they were
    captured at; a tick without a frame has an empty frame_time_s)."""
    mp4, table = Path(mp4), Path(table)
    h, w = s.frames.shape[1:3]
    vw = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), s.control_hz, (w, h))
    for f in s.frames:
        vw.write(cv2.cvtColor(np.asarray(f), cv2.COLOR_RGB2BGR))
    vw.release()
    tick_of_frame = np.round(s.camera_t * s.control_hz).astype(int)
    tick_of_cmd = np.round(s.command_t * s.control_hz).astype(int)
    for name, ticks in (("frames", tick_of_frame), ("commands", tick_of_cmd)):
        if len(np.unique(ticks)) != len(ticks):
            raise SessionError(f"two {name} fall on one host-loop tick: the one-row-per-tick CSV cannot hold them")
    frames_at = {int(k): float(t) for k, t in zip(tick_of_frame, s.camera_t)}
    cmds_at = {int(k): i for i, k in enumerate(tick_of_cmd)}
    with table.open("w", newline="") as fh:
        wr = csv.writer(fh)
        wr.writerow(list(REQUIRED) + ["instruction", "source", "human_takeover"])
        for k in range(min(min(frames_at), min(cmds_at)), max(max(frames_at), max(cmds_at)) + 1):
            i = cmds_at.get(k)
            ft = f"{frames_at[k]:.6f}" if k in frames_at else ""
            if i is None:
                wr.writerow([ft, "", "", "", "", "", "", "", ""])
            else:
                wr.writerow([ft, f"{s.command_t[i]:.6f}", *[f"{v:.6f}" for v in s.motors[i]], s.instruction[i],
                             s.source[i], int(s.human_takeover[i])])
    return mp4, table
