"""`endolift-twin calibrate`: fit the twin's motor calibration (mm and degrees per motor
unit) and the command-to-motion latency to real sessions, by the same twin search as
`compare` (`teleop.real.search.estimate`), one session at a time; the fit is the median
over the sessions. Writes a calibration file (`twin.calibration`)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from teleop.real.search import SearchConfig, estimate
from teleop.errors import SessionError
from teleop.real.session import read_real
from twin.calibration import FORMAT, default_config
from twin.config import COMPARE_RENDER


def calibrate(paths: list[str | Path], phantom: str | None, out: str | Path,
              search: SearchConfig = SearchConfig(), progress: bool = True) -> dict:
    out = Path(out)
    cfg = COMPARE_RENDER.applied(default_config())      # the twin every session is fitted in
    fits = []
    for p in paths:
        s = read_real(p, frames_in_memory=False)
        name = phantom or s.phantom
        if not name:
            raise SessionError(f"{p} names no phantom; pass --phantom NAME")
        est = estimate(name, cfg, s, search, progress)
        # before and after alike: the search window's score at the twin's own drive and at the fit
        fits.append({"session": str(p), "phantom": name, "latency_ms": est["latency_ms"],
                     "mm_per_unit": cfg.scope.mm_per_unit * est["axial_scale"],
                     "deg_per_unit": cfg.scope.deg_per_unit * est["bend_scale"],
                     "ssim_before": est["score_ssim_nominal"], "ssim_after": est["score_ssim"]})
    calib = {"format": FORMAT,
             "mm_per_unit": float(np.median([f["mm_per_unit"] for f in fits])),
             "deg_per_unit": float(np.median([f["deg_per_unit"] for f in fits])),
             "latency_ms": float(np.median([f["latency_ms"] for f in fits])),
             "fitted_on": fits}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(calib, indent=2))
    return calib
