"""Procedural mucosa textures: tileable colour noise plus branching submucosal
vessels, one style per organ. Tileable in both directions, since the lumen mesh
wraps u around the wall and repeats v along it."""

from __future__ import annotations

import cv2
import numpy as np
from scipy import ndimage

STYLES = {
    # base RGB, vessel RGB, vessel density, mottling strength
    "colon": ((214, 128, 104), (150, 38, 44), 1.0, 0.10),
    "lung": ((222, 160, 148), (168, 58, 66), 0.8, 0.07),
    "stomach": ((200, 92, 74), (130, 30, 36), 0.45, 0.16),
    "custom": ((210, 125, 105), (150, 40, 45), 0.8, 0.10),
}


def periodic_noise(rng: np.random.Generator, size: int, beta: float) -> np.ndarray:
    """1/f^beta noise on a torus, normalised to zero mean and unit std."""
    fx = np.fft.fftfreq(size)[:, None]
    fy = np.fft.fftfreq(size)[None, :]
    f = np.sqrt(fx**2 + fy**2)
    f[0, 0] = 1.0
    spec = (rng.normal(size=(size, size)) + 1j * rng.normal(size=(size, size))) / f**beta
    spec[0, 0] = 0
    n = np.real(np.fft.ifft2(spec))
    return (n - n.mean()) / (n.std() + 1e-12)


def _vessel(rng, canvas, start, heading, width, length, depth=0):
    p = np.array(start, dtype=np.float64)
    pts = [p.copy()]
    for _ in range(int(length)):
        heading += rng.normal(0, 0.18)
        p = p + 4.0 * np.array([np.cos(heading), np.sin(heading)])
        pts.append(p.copy())
        if depth < 3 and rng.random() < 0.025:
            _vessel(rng, canvas, p, heading + rng.choice([-1, 1]) * rng.uniform(0.5, 1.1),
                    max(1.0, width * 0.65), length * 0.55, depth + 1)
    poly = np.array(pts)
    size = canvas.shape[0]
    for dx in (-size, 0, size):          # draw the wrapped copies: the texture tiles
        for dy in (-size, 0, size):
            q = np.round((poly + [dx, dy]) * 16).astype(np.int32)
            cv2.polylines(canvas, [q], False, 1.0, thickness=max(1, int(round(width))),
                          lineType=cv2.LINE_AA, shift=4)


def mucosa_texture(style: str, seed: int, size: int = 1024) -> np.ndarray:
    """RGB uint8 [size, size, 3]."""
    base, vessel, density, mottle = STYLES[style]
    rng = np.random.default_rng(seed)
    low = periodic_noise(rng, size, 1.6)
    fine = periodic_noise(rng, size, 0.6)
    img = np.array(base, np.float64)[None, None, :] * (1.0 + mottle * low[..., None] + 0.035 * fine[..., None])
    vessels = np.zeros((size, size), np.float32)
    for _ in range(int(26 * density)):
        _vessel(rng, vessels, rng.uniform(0, size, 2), rng.uniform(0, 2 * np.pi), rng.uniform(1.5, 3.5),
                rng.uniform(60, 160))
    # scipy, not cv2.GaussianBlur: OpenCV picks its SIMD kernels by CPU and their float
    # rounding differs, so texels near a grey level flipped and a session's frames did
    # not replay exactly on another machine; wrapped, because the texture tiles
    vessels = ndimage.gaussian_filter(np.clip(vessels, 0, 1).astype(np.float64), 1.2, mode="wrap", truncate=4.0)
    # deeper vessels look bluish and blurred, superficial ones sharp and red
    img = img * (1 - 0.55 * vessels[..., None]) + np.array(vessel)[None, None] * 0.55 * vessels[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)
