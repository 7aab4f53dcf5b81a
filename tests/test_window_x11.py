"""The teleop window and the hand-off demo on a real X display (Xvfb with Mesa), with
the tip camera's EGL renderer in the same process, run as a person runs them: the
window is found on the screen, key presses arrive as X events, the screenshot is what
the X server shows. The screenshots are kept in the test's folder."""

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from teleop.sessions.replay import replay_session
from teleop.sessions.reader import SessionReader
from teleop.window import DIM

pytestmark = pytest.mark.x11


def _cli(*args):
    return [sys.executable, "-m", "endolift.cli", *args]


def _finish(proc, timeout=120):
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"did not end within {timeout} s: {err[-2000:]}")
    assert proc.returncode == 0, err[-2000:]
    return out


def _looks_like_the_window(img):
    assert img.shape == (480, 2 * 480 + 340, 3)
    tip, outside, panel = img[:, :480], img[:, 480:960], img[:, 960:]
    assert tip.mean() > 30 and tip.std() > 15                       # a lit lumen, not a black frame
    assert (outside.min(axis=2) > 220).sum() > 100                   # the tube in the outside view
    assert (panel.max(axis=2) > 120).sum() > 2000                    # the status panel's text


def _shows(panel, text, color, font_px=22) -> bool:
    """Whether the panel (RGB) shows `text` exactly as the window draws it."""
    import cv2
    import pygame

    from teleop.window import BG

    pygame.font.init()
    label = pygame.font.Font(None, font_px).render(text, True, color, BG)
    template = np.ascontiguousarray(pygame.surfarray.array3d(label).swapaxes(0, 1))
    return cv2.matchTemplate(panel, template, cv2.TM_SQDIFF_NORMED).min() < 1e-3


def _rate_shown(header, phantom: str) -> float | None:
    """The loop rate the header shows, read back by drawing the header's whole line as the
    window does (`{phantom}   t {time:6.2f} s   {rate:4.1f} Hz`): the glyphs of a string sit
    at fractional advances, so "20.1 Hz" drawn alone need not match it drawn after the
    time. The time is found first (every value up to 60 s), then the rate with it."""
    times = [t / 100 for t in range(6000) if _shows(header, f"{phantom}   t {t / 100:6.2f} s", DIM)]
    if len(times) != 1:
        return None
    line = f"{phantom}   t {times[0]:6.2f} s   "
    shown = [r / 10 for r in range(1000) if _shows(header, f"{line}{r / 10:4.1f} Hz", DIM)]
    return shown[0] if len(shown) == 1 else None


def test_keyboard_drives_the_scope_in_a_real_window_and_the_session_replays(x_display, tmp_path):
    rec = tmp_path / "teleop.h5"
    proc = subprocess.Popen(_cli("teleop", "--phantom", "colon", "--record", str(rec)), env=x_display.env(),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        window = x_display.wait_window(proc)
        x_display.focus(window)
        time.sleep(0.5)
        x_display.hold("w", 2.0)                 # advance
        x_display.hold("Right", 1.0)             # bend right
        img = x_display.screenshot(tmp_path / "teleop_window.png", window)
        x_display.xdotool("key", "Escape")       # quit
    finally:
        out = _finish(proc)
    assert json.loads(out.strip().splitlines()[-1])["recorded_steps"] > 20      # 3.5 s of keys at 20 Hz, or less on a busy machine
    _looks_like_the_window(img)
    with SessionReader(rec) as s:
        a, depth, bend = s.column("action"), s.column("depth"), s.column("bend")
        wall = s.column("wall_time")
        assert set(s.column("source")) == {"teleop"}
    advancing, bending_right = a[:, 0] < 0, a[:, 2] > 0
    assert not np.any(a[:, 0] > 0)
    # Each held key acts on every step while it is down, for as long as it is down. The
    # step count follows the loop's rate, which the machine sets (bench measures speed),
    # so the hold is checked on the recorded wall clock: 2.0 s of W, then 1.0 s of Right.
    for held, hold_s, min_steps in ((advancing, 2.0, 8), (bending_right, 1.0, 4)):
        idx = np.flatnonzero(held)
        assert len(idx) >= min_steps and np.all(np.diff(idx) == 1)
        assert hold_s - 0.5 < wall[idx[-1]] - wall[idx[0]] < hold_s + 0.5
    first_bend = np.flatnonzero(bending_right)[0]
    assert np.flatnonzero(advancing)[-1] < first_bend             # W released before the arrow went down
    assert depth[first_bend] - depth[0] > 15.0                     # mm: the scope went in
    assert bend[-1, 1] - bend[first_bend - 1, 1] > 3.0             # deg: and the tip bent right
    report = replay_session(rec, frames=True)
    assert report.ok and report.max_tip_dev_mm == 0.0


def test_the_teleop_window_shows_the_lung_breathing_and_the_session_replays(x_display, tmp_path):
    """No key is pressed: the scope stays where it starts, the airway moves in the tip view."""
    rec = tmp_path / "breathing.h5"
    proc = subprocess.Popen(_cli("teleop", "--phantom", "lung", "--motion", "breathing", "--record", str(rec)),
                            env=x_display.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        window = x_display.wait_window(proc)
        x_display.focus(window)
        time.sleep(1.0)
        first = x_display.screenshot(tmp_path / "breathing_0.png", window)
        time.sleep(1.5)                          # over a third of a 4 s breath
        later = x_display.screenshot(tmp_path / "breathing_1.png", window)
        x_display.xdotool("key", "Escape")
    finally:
        _finish(proc)
    _looks_like_the_window(later)
    assert np.abs(first[:, :480].astype(int) - later[:, :480]).mean() > 1.0
    with SessionReader(rec) as s:
        assert s.attrs["twin_config"]["tissue"]["motion"]["kind"] == "breathing"
        assert np.all(s.column("action") == 0.0) and s.num_steps > 20
        depth = s.column("depth")
    assert np.ptp(depth) < 0.5                   # mm: the scope stayed where it was
    report = replay_session(rec, frames=True)
    assert report.ok and report.max_tip_dev_mm == 0.0 and report.episodes[0].max_frame_dev == 0.0


def test_handoff_demo_runs_live_in_a_real_window(x_display, tmp_path):
    out_dir = tmp_path / "handoff"
    proc = subprocess.Popen(_cli("handoff", "--phantom", "colon", "--out", str(out_dir), "--json"),
                            env=x_display.env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        window = x_display.wait_window(proc)
        time.sleep(5.0)                          # past the hand-off at 2.5 s: the policy drives
        img = x_display.screenshot(tmp_path / "handoff_window.png", window)
    finally:
        out = _finish(proc, timeout=300)
    _looks_like_the_window(img)
    header = img[:40, 960:]
    assert _shows(header, "colon", DIM)             # the matcher reads the panel's header ...
    rate = _rate_shown(header, "colon")             # ... which shows the measured rate, not a literal 0
    assert rate is not None and rate > 5.0, rate
    report = json.loads(out)
    with SessionReader(out_dir / "handoff.h5") as s:
        assert s.complete and {"teleop", "policy"} <= set(s.column("source"))
    assert report["realtime"] and report["trials"] == 2
