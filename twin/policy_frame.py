"""The policy's view of a tip-camera frame, the one resize that training (the frame cache),
inference (`Policy`), the Gymnasium environment and the camera share, so what a policy
is served is what it was trained on, to the bit. Imports OpenCV and numpy only."""

from __future__ import annotations

import cv2
import numpy as np


def policy_frame(rgb: np.ndarray, size: int) -> np.ndarray:
    """[H, W, 3] uint8 -> [size, size, 3] uint8 by area averaging (the frame itself when
    it is already that size)."""
    if rgb.shape[:2] == (size, size):
        return rgb
    return cv2.resize(rgb, (size, size), interpolation=cv2.INTER_AREA)
