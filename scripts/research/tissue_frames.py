"""Two figures of the tissue the camera sees (docs/twin.md#walls):

- OUT/tissue_dent.png: the tip pressed on the colon wall (8 N), the wall drawn rigid, drawn
  yielding, and their difference (x8);
- OUT/tissue_breath.png: the tip held still in a lung airway over one breath (gl renderer).

    python scripts/research/tissue_frames.py docs/img
"""

import argparse
import math
from pathlib import Path

import cv2
import numpy as np

from twin.config import RenderMode, TwinConfig
from twin.demonstrator import Demonstrator
from twin.mode import Mode
from twin.sim import Twin
from twin.wall_probe import press_tip


def label(img: np.ndarray, text: str) -> np.ndarray:
    img = np.ascontiguousarray(img[..., ::-1])
    cv2.putText(img, text, (8, img.shape[0] - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def dent_figure(out: Path, force_n: float = 8.0, px: int = 320) -> None:
    with Twin("colon", RenderMode(visible_dent=True).applied(TwinConfig())) as tw:
        obs = press_tip(tw, seed=1, force_n=force_n)
        eye, rot = tw.tip_pose()
        rigid = tw.camera.render(eye, rot)[0]
        yielding = tw.camera.render(eye, rot, dents=tw.dents())[0]
    diff = np.clip(np.abs(yielding.astype(int) - rigid) * 8, 0, 255).astype(np.uint8)
    tiles = [cv2.resize(x, (px, px), interpolation=cv2.INTER_AREA) for x in (rigid, yielding, diff)]
    row = [label(tiles[0], f"rigid wall, {obs.tip_contact_force_n:.1f} N"),
           label(tiles[1], f"yielding, indentation {obs.wall_indent_mm:.2f} mm"), label(tiles[2], "difference x8")]
    cv2.imwrite(str(out / "tissue_dent.png"), np.hstack(row))


def breath_figure(out: Path, px: int = 240, shots: int = 5) -> None:
    cfg = RenderMode(renderer="gl", motion="breathing").applied(TwinConfig())
    with Twin("lung", cfg) as tw:
        obs = tw.reset(seed=0, options={"motion_t0_s": 0.0})
        demo = Demonstrator.for_twin(tw)
        for _ in range(120):                        # into the airways, where the breath moves them
            obs = tw.step(demo.act(obs, Mode.ADVANCE), render=False)
        period = 60.0 / cfg.tissue.motion.breaths_per_min
        every = int(round(period * tw.cfg.physics.control_hz / (shots - 1)))
        row, t0 = [], tw.motion_time(tw.step_count)
        for k in range(shots):
            t = tw.motion_time(tw.step_count)
            row.append(label(cv2.resize(tw.render_frame(), (px, px), interpolation=cv2.INTER_AREA),
                             f"+{t - t0:.1f} s, inspiration {(1 - math.cos(2 * math.pi * t / period)) / 2:.2f}"))
            for _ in range(every if k < shots - 1 else 0):
                tw.step([0.0, 0.0, 0.0], render=False)
    cv2.imwrite(str(out / "tissue_breath.png"), np.hstack(row))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("out")
    a = ap.parse_args()
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    dent_figure(out)
    breath_figure(out)
    print(out / "tissue_dent.png", out / "tissue_breath.png")


if __name__ == "__main__":
    main()
