"""The compare report as people look at it: headless Chromium (Debian's `chromium`)
loads the HTML page, images and all, and saves what it shows as a PNG."""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from pathlib import Path

from teleop.errors import SessionError

BROWSERS = ("chromium", "chromium-browser", "google-chrome")


def browser() -> str:
    for name in BROWSERS:
        path = shutil.which(name)
        if path:
            return path
    raise SessionError("a screenshot of the report needs Chromium (Debian: apt install chromium)")


def screenshot(html: str | Path, out: str | Path, width: int = 1000, height: int = 1400,
               timeout_s: float = 120.0) -> Path:
    """`out` (PNG): the page at `html` as a `width` x `height` browser window shows it."""
    html, out = Path(html).resolve(), Path(out)
    with tempfile.TemporaryDirectory() as profile:     # a fresh profile: no first-run state, no lock
        cmd = [browser(), "--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
               f"--user-data-dir={profile}", f"--window-size={width},{height}",
               f"--screenshot={out.resolve()}", html.as_uri()]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
    if r.returncode != 0 or not out.is_file():
        last = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise SessionError(f"Chromium could not render {html.name} (exit {r.returncode}): {last}")
    return out
