"""Importing the layout many labs have: an MP4 of the tip camera plus a CSV of the host
loop, rows in time order:

    frame_time_s,command_time_s,M1,M2,M3,M4[,instruction][,source][,human_takeover]

`frame_time_s` is when the tick's frame was captured (empty: the frame was dropped, the
MP4 has no frame for that row); `command_time_s` when the motor targets M1..M4 were
sent (empty: no command this tick). The MP4's frames belong, in order, to the rows
with a frame time. A CSV cut mid-line or an MP4 shorter than its rows imports up to
where it breaks, with a note.

Columns are found by their header names, in any order; the file is read as UTF-8 (a BOM
and CRLF line ends are fine, quoted fields may hold commas). Columns outside the schema
are kept aside under `extra/` with a note. The camera may run at its own rate: rows with
a frame time and no command, and rows with a command and no frame, are both fine (a
30 fps camera against a 20 Hz host loop). Frames of any size are mapped to the twin's
480x480 view around the endoscope's field of view (field_of_view.py), with a note."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import cv2
import numpy as np

from teleop.errors import SessionError
from teleop.real.field_of_view import find_field_of_view
from teleop.real.session import RealSession

REQUIRED = ("frame_time_s", "command_time_s", "M1", "M2", "M3", "M4")
OPTIONAL = ("instruction", "source", "human_takeover")


def _float(x: str) -> float:
    return float(x) if x.strip() else np.nan


def import_mp4_csv(mp4: str | Path, table: str | Path, *, phantom: str = "", start_depth_mm: float = 0.0,
                   start_bend_deg=(0.0, 0.0), control_hz: float = 20.0, robot: str = "") -> RealSession:
    mp4, table = Path(mp4), Path(table)
    for p in (mp4, table):
        if not p.is_file():
            raise SessionError(f"{p} does not exist")
    notes = []
    try:
        text = table.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as e:
        raise SessionError(f"{table} is not UTF-8 text (byte {e.start}): save the CSV as UTF-8") from None
    with io.StringIO(text, newline="") as fh:
        reader = csv.DictReader(fh)
        cols = [c.strip() for c in reader.fieldnames or []]
        reader.fieldnames = cols
        missing = [c for c in REQUIRED if c not in cols]
        if missing:
            raise SessionError(f"{table} is not a host-loop CSV: missing column(s) {', '.join(missing)} "
                               f"(needs {', '.join(REQUIRED)})")
        others = [c for c in cols if c not in REQUIRED + OPTIONAL and c]
        rows, extra = [], {c: [] for c in others}
        for i, row in enumerate(reader):
            try:
                rows.append((_float(row["frame_time_s"]), _float(row["command_time_s"]),
                             [_float(row[f"M{k}"]) for k in range(1, 5)],
                             row.get("instruction") or "", row.get("source") or "real",
                             (row.get("human_takeover") or "0").strip().lower() in ("1", "true")))
            except (TypeError, ValueError, AttributeError):
                notes.append(f"{table}: row {i + 2} is incomplete or not numbers: imported the {len(rows)} rows before")
                break
            for c in others:
                extra[c].append(row.get(c) or "")
    if others:
        notes.append(f"{table}: column(s) {', '.join(others)} are not in the session schema: kept aside under "
                     f"extra/, one entry per CSV row")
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
    frames = np.stack(frames)
    fov = find_field_of_view(frames)
    if not fov.transform.identity or fov.mask is not None:
        frames = np.stack([fov.transform.apply(f) for f in frames])
        notes.append(f"{mp4}: {fov.describe()}")
    cam_t = frame_t[np.isfinite(frame_t)][:len(frames)]
    cmd = [(r[1], r[2], r[3], r[4], r[5]) for r in rows if np.isfinite(r[1]) and np.all(np.isfinite(r[2]))]
    if not cmd:
        raise SessionError(f"{table} has no complete command (command_time_s with M1..M4)")
    return RealSession(cam_t, frames, np.array([c[0] for c in cmd]), np.array([c[1] for c in cmd]),
                       np.array([c[2] for c in cmd]), np.array([c[3] for c in cmd]), np.array([c[4] for c in cmd]),
                       None, [], control_hz, phantom, start_depth_mm, tuple(start_bend_deg), robot, notes,
                       fov.mask, "" if fov.transform.identity else fov.transform.to_json(),
                       {c: np.array(v) for c, v in extra.items()})


def export_mp4_csv(s: RealSession, mp4: str | Path, table: str | Path, frame_of=None) -> tuple[Path, Path]:
    """The inverse: a session as the lab layout (frames on the command ticks they were
    captured at; a tick without a frame has an empty frame_time_s). `frame_of` maps each
    480x480 view to the camera's frame (e.g. real_like.LabCamera)."""
    mp4, table = Path(mp4), Path(table)
    frame_of = frame_of or (lambda view: view)
    h, w = frame_of(np.asarray(s.frames[0])).shape[:2]
    fps = (len(s.camera_t) - 1) / max(s.camera_t[-1] - s.camera_t[0], 1e-9)
    vw = cv2.VideoWriter(str(mp4), cv2.VideoWriter_fourcc(*"mp4v"), float(np.round(fps)), (w, h))
    for f in s.frames:
        vw.write(cv2.cvtColor(frame_of(np.asarray(f)), cv2.COLOR_RGB2BGR))
    vw.release()
    # one row per host-loop tick where a frame and a command share it; a camera at its own
    # rate adds rows of a frame alone, a dropped frame leaves a command alone
    cmd_of_tick = {int(k): i for i, k in enumerate(np.round(s.command_t * s.control_hz).astype(int))}
    rows, merged = [], set()
    for t in s.camera_t:
        i = cmd_of_tick.get(int(round(t * s.control_hz)))
        i = None if i in merged else i          # a second frame on the tick gets a row of its own
        merged.add(i)
        rows.append((float(t), float(t), i))
    rows += [(float(s.command_t[i]), None, i) for i in range(len(s.command_t)) if i not in merged]
    with table.open("w", newline="", encoding="utf-8") as fh:
        wr = csv.writer(fh)           # the csv module's dialect: CRLF line ends, quotes where a field needs them
        wr.writerow(REQUIRED + OPTIONAL)
        for _, ft, i in sorted(rows, key=lambda r: r[0]):
            ft = "" if ft is None else f"{ft:.6f}"
            if i is None:
                wr.writerow([ft, "", "", "", "", "", "", "", ""])
            else:
                wr.writerow([ft, f"{s.command_t[i]:.6f}", *[f"{v:.6f}" for v in s.motors[i]], s.instruction[i],
                             s.source[i], int(s.human_takeover[i])])
    return mp4, table
