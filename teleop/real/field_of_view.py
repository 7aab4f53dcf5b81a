"""The endoscope's field of view in a lab camera's frames, and the map to the twin's view.

Lab video rarely comes as the twin's 480x480 tip view: a 640x480 capture card adds black
side bars, and most endoscopes show their image inside a circular (or rounded) mask with
black outside it. Import finds that field of view once per session: the pixels never
lit in any of a sample of frames and connected to the frame's edge are outside (a dark
lumen inside the image stays inside, as it is not connected to the edge). The frames are
then cut to the square around the field of view (padded with black where the square
runs past the frame: a letterbox), resized to 480x480, and the field of view's mask is
kept with the session, so that `compare` scores only what the endoscope shows and masks
the twin's frame the same way."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from teleop.errors import SessionError

VIEW_PX = 480          # the twin's tip view
DARK = 16              # grey level a pixel never exceeds when it lies outside the endoscope's image
SAMPLE = 64            # frames looked at to find it


@dataclass(frozen=True)
class ViewTransform:
    """Source frame -> twin view: the square crop (x0, y0, side in source pixels; it may run
    past the frame's edges, where black is padded) resized to `VIEW_PX`."""

    source_wh: tuple[int, int]
    crop: tuple[int, int, int]

    def apply(self, frame: np.ndarray) -> np.ndarray:
        x0, y0, side = self.crop
        h, w = frame.shape[:2]
        pad = max(0, -x0, -y0, x0 + side - w, y0 + side - h)
        if pad:
            frame = cv2.copyMakeBorder(frame, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
        sq = frame[y0 + pad:y0 + pad + side, x0 + pad:x0 + pad + side]
        if side == VIEW_PX:
            return np.ascontiguousarray(sq)
        return cv2.resize(sq, (VIEW_PX, VIEW_PX), interpolation=cv2.INTER_AREA if side > VIEW_PX else cv2.INTER_LINEAR)

    @property
    def identity(self) -> bool:
        return tuple(self.source_wh) == (VIEW_PX, VIEW_PX) and tuple(self.crop) == (0, 0, VIEW_PX)

    def to_json(self) -> str:
        return json.dumps(asdict(self))


@dataclass(frozen=True)
class FieldOfView:
    transform: ViewTransform
    mask: np.ndarray | None      # (480, 480) bool in the twin view; None: every pixel shows the scene

    def describe(self) -> str:
        w, h = self.transform.source_wh
        x0, y0, side = self.transform.crop
        shape = "" if self.mask is None else f", outside the endoscope's image masked ({100 * (1 - self.mask.mean()):.0f} % of the view)"
        return (f"frames {w}x{h} -> {VIEW_PX}x{VIEW_PX}: the square x {x0}..{x0 + side}, y {y0}..{y0 + side} around "
                f"the endoscope's field of view{shape}")


def find_field_of_view(frames: np.ndarray) -> FieldOfView:
    """The field of view of (N, H, W, 3) uint8 frames (module doc)."""
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise SessionError(f"camera frames must be (N, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    h, w = frames.shape[1:3]
    lit = np.zeros((h, w), bool)
    for i in np.linspace(0, len(frames) - 1, min(SAMPLE, len(frames))).astype(int):
        lit |= frames[i].max(axis=2) > DARK
    _, labels = cv2.connectedComponents((~lit).astype(np.uint8), connectivity=4)
    edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
    outside = np.isin(labels, edge[edge != 0]) & ~lit
    inside = ~outside
    ys, xs = np.nonzero(inside)
    if len(xs) < 0.01 * h * w:
        raise SessionError(f"the camera frames are black ({len(xs)} of {h * w} pixels ever lit): no field of view")
    x0, x1, y0, y1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
    side = int(max(x1 - x0, y1 - y0))
    crop = (int(round((x0 + x1 - side) / 2)), int(round((y0 + y1 - side) / 2)), side)
    transform = ViewTransform((int(w), int(h)), crop)
    view_mask = transform.apply(inside.astype(np.uint8) * 255) > 127
    view_mask = cv2.erode(view_mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)   # not the rim
    return FieldOfView(transform, None if view_mask.mean() > 0.995 else view_mask)
