"""Outside view of the scope in the phantom, drawn like a fluoroscopy image: the lumen
as an x-ray density (surface samples splatted along the view axis), the centerlines,
the start region (green) and the target regions (red), and the tube as a polyline
with the tip in orange. The lumen image is computed once per phantom; each frame only
draws the scope on top."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d

from twin.phantoms import Phantom


class OutsideView:
    def __init__(self, phantom: Phantom, size_px: int = 480, margin: float = 0.06):
        self.phantom = phantom
        self.size = size_px
        mesh = o3d.io.read_triangle_mesh(str(phantom.mesh_path))
        o3d.utility.random.seed(1)
        pts = np.asarray(mesh.sample_points_uniformly(250_000).points)
        # view along the axis of least extent (bench phantoms lie flat), from above, with
        # the entry on the left
        center = pts.mean(0)
        _, _, vt = np.linalg.svd(pts - center, full_matrices=False)
        a0, normal = vt[0], vt[2]
        if np.dot(phantom.targets[0].center - phantom.entry_point, a0) < 0:
            a0 = -a0
        if normal[2] < 0:
            normal = -normal
        self.axes = np.stack([a0, np.cross(normal, a0)])
        uv = (pts - center) @ self.axes.T
        lo, hi = uv.min(0), uv.max(0)
        span = float((hi - lo).max()) * (1 + 2 * margin)
        self.center, self.lo = center, (lo + hi) / 2 - span / 2
        self.scale = size_px / span
        px = self._px(pts)
        hist = np.zeros((size_px, size_px), np.float32)
        ok = (px[:, 0] >= 0) & (px[:, 0] < size_px) & (px[:, 1] >= 0) & (px[:, 1] < size_px)
        np.add.at(hist, (px[ok, 1], px[ok, 0]), 1.0)
        hist = cv2.GaussianBlur(hist, (0, 0), 1.2)
        dens = np.clip(hist / (np.percentile(hist[hist > 0], 97) + 1e-9), 0, 1)
        bg = np.array([28, 30, 38], np.float32)
        fg = np.array([205, 185, 170], np.float32)
        img = bg + (fg - bg) * (dens[..., None] ** 0.7)
        self.background = img.astype(np.uint8)
        for b in phantom.branches:
            cv2.polylines(self.background, [self._px(b.centerline.points)], False, (90, 110, 140), 1, cv2.LINE_AA)
        self._region(phantom.start, (60, 200, 80))
        for t in phantom.targets:
            self._region(t, (70, 70, 235))

    def _px(self, pts: np.ndarray) -> np.ndarray:
        uv = (np.asarray(pts) - self.center) @ self.axes.T
        p = (uv - self.lo) * self.scale
        return np.stack([p[:, 0], self.size - 1 - p[:, 1]], 1).astype(np.int32)

    def _region(self, region, color) -> None:
        c = tuple(int(v) for v in self._px(region.center[None])[0])
        cv2.circle(self.background, c, max(3, int(region.radius * self.scale)), color, 1, cv2.LINE_AA)
        cv2.drawMarker(self.background, c, color, cv2.MARKER_STAR, 10, 1, cv2.LINE_AA)

    def draw(self, tube_points: np.ndarray) -> np.ndarray:
        """BGR image [size, size, 3] with the tube (proximal to distal points) drawn."""
        img = self.background.copy()
        p = self._px(tube_points)
        cv2.polylines(img, [p], False, (235, 235, 235), 3, cv2.LINE_AA)
        cv2.circle(img, tuple(int(v) for v in p[-1]), 5, (0, 140, 255), -1, cv2.LINE_AA)
        return img


def side_by_side(tip_rgb: np.ndarray, outside_bgr: np.ndarray, lines: list[str]) -> np.ndarray:
    """Tip view (RGB) beside the outside view, with a caption strip; returns BGR."""
    h = tip_rgb.shape[0]
    out = outside_bgr if outside_bgr.shape[0] == h else cv2.resize(outside_bgr, (h, h))
    img = np.hstack([tip_rgb[..., ::-1], out])
    strip = np.full((18 * len(lines) + 8, img.shape[1], 3), 16, np.uint8)
    for i, text in enumerate(lines):
        cv2.putText(strip, text, (8, 18 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (230, 230, 230), 1, cv2.LINE_AA)
    return np.vstack([img, strip])
