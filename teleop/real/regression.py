"""A real-robot session as a regression test: drive the twin with the session's commands
at its stored latency and scales (attribute `regression_drive`) and hold the twin's mean
frame similarity to the floor stored with it (attribute `regression_ssim_min`). `replay`
and the pytest plugin both run this."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import h5py

from teleop.real.session import REAL_FORMAT


def is_real_session(path: str | Path) -> bool:
    """True for a file written by `import` (format 'endolift-real-session')."""
    try:
        with h5py.File(path, "r") as f:
            return f.attrs.get("format") == REAL_FORMAT
    except OSError:            # an interrupted twin recording, or not HDF5: the session reader says which
        return False


@dataclass(frozen=True)
class RealReplay:
    ssim_mean: float           # the twin's frames against the real ones, mean SSIM over the frames
    floor: float               # regression_ssim_min (0 when the file has none)
    frames: int

    @property
    def ok(self) -> bool:
        return self.ssim_mean >= self.floor

    def describe(self) -> str:
        rel = "at or above" if self.ok else "below"
        return f"the twin's mean SSIM against the real frames is {self.ssim_mean:.3f}, {rel} its floor {self.floor:.3f}"


def replay_real(path: str | Path) -> RealReplay:
    from teleop.real.drive import Drive, replay, small_grey, ssim_scores
    from teleop.real.session import read_real
    from twin.config import TwinConfig
    from twin.sim import Twin

    with h5py.File(path, "r") as f:
        floor = float(f.attrs.get("regression_ssim_min", 0.0))
        drive = Drive(**json.loads(f.attrs.get("regression_drive", "{}")))
    s = read_real(path, frames_in_memory=False)
    with Twin(s.phantom, TwinConfig()) as twin:      # the drive carries the scales, not a calibration
        scores = ssim_scores(s, replay(twin, s, drive, keep=small_grey)["frames"])
    return RealReplay(float(scores.mean()), floor, len(scores))
