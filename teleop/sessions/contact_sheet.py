"""A picture of a recorded session: per episode a row of tip-camera frames (start,
around the trigger, end) captioned with step, instruction and axial action. Around a
trigger the two middle frames show intent aliasing: nearly the same view, opposite
actions. Frames are read back from the file, so the sheet also shows what was stored."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from teleop.sessions.reader import SessionReader

THUMB = 240


def _thumb(frame: np.ndarray, lines: list[str], color) -> np.ndarray:
    img = cv2.resize(frame[..., ::-1], (THUMB, THUMB), interpolation=cv2.INTER_AREA)
    strip = np.full((8 + 17 * len(lines), THUMB, 3), 16, np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(strip, text, (6, 15 + 17 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.42, color if i == 1 else (220, 220, 220),
                    1, cv2.LINE_AA)
    return np.vstack([img, strip])


def episode_rows(reader: SessionReader, index: int) -> list[int]:
    """Steps to show: start, the last two before a switch and the first after it, end."""
    ep = reader.episode(index)
    ins = ep.steps["instruction"]
    switch = np.flatnonzero(ins[1:] != ins[:-1])
    if switch.size:
        k = int(switch[0]) + 1
        picks = [0, max(k - 2, 0), k - 1, k, ep.length - 1]
    else:
        picks = [0, ep.length // 3, 2 * ep.length // 3, ep.length - 1]
    return sorted(set(picks))


def _captions(r: SessionReader) -> dict[str, np.ndarray]:
    """The columns tiles are captioned from, read once per sheet."""
    return {k: r.column(k) for k in ("mode", "action", "instruction", "source")}


def _tile(r: SessionReader, cols: dict, row: int, first_line: str) -> np.ndarray:
    a = cols["action"][row]
    return _thumb(r.frame(row), [first_line, cols["instruction"][row],
                                 f"a_fwd {a[0]:+.0f}  a_ud {a[1]:+.0f}  a_lr {a[2]:+.0f}"],
                  (60, 70, 235) if cols["mode"][row] == "retract" else (90, 210, 110))


def steps_sheet(path: str | Path, rows: list[int], out: str | Path) -> Path:
    """One row of frames at the given session rows, captioned with step and source."""
    with SessionReader(path) as r:
        cols = _captions(r)
        tiles = [_tile(r, cols, k, f"step {k}, {cols['source'][k]}") for k in rows]
    out = Path(out)
    cv2.imwrite(str(out), np.hstack(tiles))
    return out


def session_sheet(path: str | Path, out: str | Path, max_episodes: int = 6) -> Path:
    rows = []
    with SessionReader(path) as r:
        cols = _captions(r)
        for e in range(min(r.num_episodes, max_episodes)):
            start = r.episode(e).start
            tiles = [_tile(r, cols, start + t, f"episode {e}, step {t}") for t in episode_rows(r, e)]
            tiles += [np.zeros_like(tiles[0])] * (5 - len(tiles))
            rows.append(np.hstack(tiles))
    out = Path(out)
    cv2.imwrite(str(out), np.vstack(rows))
    return out
