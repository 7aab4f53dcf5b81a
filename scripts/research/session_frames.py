"""Frames of a twin session recorded without them, re-rendered by exact replay, as one
contact sheet: the tip view at chosen steps of each session's first episode, one row per
session, with depth and contact force under each frame.

    python scripts/research/session_frames.py OUT.png SESSION.h5 [SESSION2.h5 ...] --steps 0,300,600,1199
"""

import argparse
from pathlib import Path

import cv2
import numpy as np

from teleop.sessions.reader import SessionReader
from teleop.sessions.replay import replay_episode, twin_for


def row(path: str, steps: list[int], px: int) -> np.ndarray:
    tiles = []
    with SessionReader(path) as reader:
        ep = reader.episode(0)
        s = ep.steps

        def grab(i, obs):
            if i in steps:
                img = cv2.resize(obs.rgb, (px, px), interpolation=cv2.INTER_AREA)[..., ::-1].copy()
                text = f"step {i}  {s['depth'][i]:.0f} mm  {s['contact_force'][i]:.1f} N"
                cv2.putText(img, text, (4, px - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
                tiles.append(img)

        twin = twin_for(reader, render=True)
        try:
            replay_episode(twin, reader, ep, np.inf, np.inf, frames=False, render=True, before_step=grab)
        finally:
            twin.close()
    label = np.full((24, px * len(tiles), 3), 32, np.uint8)
    cv2.putText(label, f"{Path(path).parent.name}/{Path(path).name}", (4, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.5,
                (255, 255, 255), 1, cv2.LINE_AA)
    return np.vstack([label, np.hstack(tiles)])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    ap.add_argument("sessions", nargs="+")
    ap.add_argument("--steps", default="0,300,600,1199")
    ap.add_argument("--px", type=int, default=240)
    a = ap.parse_args()
    steps = [int(x) for x in a.steps.split(",")]
    rows = [row(p, steps, a.px) for p in a.sessions]
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
    cv2.imwrite(a.out, np.vstack(rows))
    print(a.out)


if __name__ == "__main__":
    main()
