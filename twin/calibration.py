"""Motor calibration fitted to a real robot (`endolift-twin calibrate`), applied to every
twin a command builds. The file is JSON:

    {"format": "endolift-twin-calibration", "mm_per_unit": 0.055, "deg_per_unit": 0.02,
     "latency_ms": 150.0, "fitted_on": [...], ...}

`endolift-twin --calibration FILE <command>` sets ENDOLIFT_TWIN_CALIBRATION, which
`default_config()` reads, so worker processes see it too; a session records the
calibrated twin configuration it was made with."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

from twin.config import TwinConfig
from twin.errors import TwinError

ENV = "ENDOLIFT_TWIN_CALIBRATION"
FORMAT = "endolift-twin-calibration"


def load_calibration(path: str | Path) -> dict:
    p = Path(path)
    if not p.is_file():
        raise TwinError(f"calibration file {p} does not exist")
    try:
        d = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise TwinError(f"calibration file {p} is not JSON: {e}") from None
    if not isinstance(d, dict) or d.get("format") != FORMAT:
        raise TwinError(f"{p} is not a calibration file (needs \"format\": \"{FORMAT}\")")
    for key in ("mm_per_unit", "deg_per_unit", "latency_ms"):
        if not isinstance(d.get(key), (int, float)) or d[key] < 0 or (key != "latency_ms" and d[key] == 0):
            raise TwinError(f"calibration file {p}: {key} must be a positive number, got {d.get(key)!r}")
    return d


def calibrated(cfg: TwinConfig, calib: dict) -> TwinConfig:
    return replace(cfg, scope=replace(cfg.scope, mm_per_unit=float(calib["mm_per_unit"]),
                                      deg_per_unit=float(calib["deg_per_unit"])))


def active_calibration() -> dict | None:
    path = os.environ.get(ENV)
    return load_calibration(path) if path else None


def default_config() -> TwinConfig:
    """The twin configuration a command builds when it is given none."""
    calib = active_calibration()
    return TwinConfig() if calib is None else calibrated(TwinConfig(), calib)
