"""The robot's own proprioception as a policy input (optional; the paper's policy sees
the frame, the instruction and the previous action only).

Six numbers, each scaled to about [-1, 1] over the working range, from what the real
platform reads off its encoders: the achieved insertion depth and the commanded one
(-M1: they part when the rollers slip or the shaft loops), the achieved bend and the
commanded one (M4 up/down, M3 left/right: they part when the wall holds the tip).
Motor positions stay in motor units, so no calibration enters the input."""

from __future__ import annotations

import numpy as np

PROPRIO_DIM = 6
DEPTH_SCALE_MM = 300.0           # achieved depth
M1_SCALE_UNITS = 6000.0          # commanded depth in M1 units (300 mm at 0.05 mm per unit)
BEND_SCALE_DEG = 90.0            # achieved bend
BEND_SCALE_UNITS = 4500.0        # commanded bend in M3/M4 units (90 deg at 0.02 deg per unit)
UD_INDICES = (2, 4)              # entries that change sign with the up/down bend (mirror augmentation)
LR_INDICES = (3, 5)              # ... with the left/right bend


def proprio_vector(depth_mm, bend_deg, motors) -> np.ndarray:
    """[..., 6] float32 from depth [...] mm, bend [..., 2] (up/down, left/right) deg and
    motors [..., 4] M1..M4 units: (depth, -M1, bend up/down, bend left/right, M4, M3)."""
    depth = np.asarray(depth_mm, dtype=np.float64)
    bend = np.asarray(bend_deg, dtype=np.float64)
    m = np.asarray(motors, dtype=np.float64)
    v = np.stack([depth / DEPTH_SCALE_MM, -m[..., 0] / M1_SCALE_UNITS,
                  bend[..., 0] / BEND_SCALE_DEG, bend[..., 1] / BEND_SCALE_DEG,
                  m[..., 3] / BEND_SCALE_UNITS, m[..., 2] / BEND_SCALE_UNITS], axis=-1)
    return np.clip(v, -2.0, 2.0).astype(np.float32)
