"""A real X display for window tests: Xvfb (Mesa behind it), windows found by their
process, key presses sent with xdotool's XTEST (the events a keyboard makes, not
synthetic ones a program may ignore), screenshots read back from the X server."""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np


class XDisplay:
    def __init__(self, width: int = 1400, height: int = 600):
        missing = [tool for tool in ("Xvfb", "xdotool") if shutil.which(tool) is None]
        if missing:
            raise RuntimeError(f"{' and '.join(missing)} not installed (Debian: xvfb, xdotool; "
                               "scripts/setup.sh --test installs them)")
        read, write = os.pipe()
        # -displayfd: the server picks a free display and writes its number when ready
        self.proc = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0", f"{width}x{height}x24",
                                      "-nolisten", "tcp", "-noreset"], pass_fds=(write,),
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        os.close(write)
        with os.fdopen(read) as f:
            number = f.readline().strip()
        if not number:
            self.proc.kill()
            raise RuntimeError(f"Xvfb did not start: {self.proc.stderr.read().decode(errors='replace')[-300:]}")
        self.name = f":{number}"

    def env(self) -> dict:
        """The environment of a program run on this display, as on a desktop."""
        env = {**os.environ, "DISPLAY": self.name}
        env.pop("SDL_VIDEODRIVER", None)        # the suite's default is SDL's dummy driver
        return env

    def xdotool(self, *args: str, timeout: float = 30.0) -> str:
        r = subprocess.run(["xdotool", *args], env=self.env(), capture_output=True, text=True, timeout=timeout)
        if r.returncode != 0:
            raise RuntimeError(f"xdotool {' '.join(args)} failed: {r.stderr.strip()}")
        return r.stdout.strip()

    def wait_window(self, proc: subprocess.Popen, timeout: float = 180.0) -> str:
        """The id of the first window `proc` maps (its _NET_WM_PID)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if proc.poll() is not None:
                raise RuntimeError(f"the program exited ({proc.returncode}) before its window appeared")
            r = subprocess.run(["xdotool", "search", "--onlyvisible", "--pid", str(proc.pid)], env=self.env(),
                               capture_output=True, text=True)
            if r.stdout.strip():
                return r.stdout.split()[0]
            time.sleep(0.25)
        raise TimeoutError(f"no window of pid {proc.pid} within {timeout:.0f} s")

    def focus(self, window: str) -> None:
        # no window manager on Xvfb: give the window the input focus and the pointer
        self.xdotool("windowfocus", "--sync", window)
        self.xdotool("mousemove", "--window", window, "20", "20")

    def hold(self, key: str, seconds: float) -> None:
        self.xdotool("keydown", key)
        time.sleep(seconds)
        self.xdotool("keyup", key)

    def geometry(self, window: str) -> tuple[int, int, int, int]:
        """x, y, width, height of the window on the screen."""
        out = dict(line.split("=") for line in self.xdotool("getwindowgeometry", "--shell", window).splitlines())
        return int(out["X"]), int(out["Y"]), int(out["WIDTH"]), int(out["HEIGHT"])

    def screenshot(self, path: Path, window: str | None = None) -> np.ndarray:
        """What the X server shows (the window's area, or the whole screen), saved as
        PNG; returned as RGB [H, W, 3]."""
        from PIL import Image, ImageGrab

        img = np.asarray(ImageGrab.grab(xdisplay=self.name).convert("RGB"))
        if window is not None:
            x, y, w, h = self.geometry(window)
            img = img[y:y + h, x:x + w]
        Image.fromarray(img).save(path)
        return img

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
