"""The teleop window, run as the user runs it (`endolift-twin teleop`) on SDL's dummy
video driver with a scripted operator; the test reads the screenshot it saves."""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from teleop.pacing import step_rate
from teleop.sessions.reader import SessionReader
from teleop.sessions.repair import needs_repair

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "examples" / "teleop_script.json"


def test_teleop_window_screenshot_and_recording(tmp_path, crash_left_h5):
    shot, rec = tmp_path / "shot.png", tmp_path / "teleop.h5"
    assert needs_repair(crash_left_h5)       # a killed session's file in the folder recorded into
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "teleop", "--phantom", "colon", "--device", "script",
                        "--script", str(SCRIPT), "--steps", "40", "--record", str(rec), "--screenshot", str(shot)],
                       capture_output=True, text=True, env={**__import__("os").environ, "SDL_VIDEODRIVER": "dummy"})
    assert r.returncode == 0, r.stderr
    assert f"repaired {crash_left_h5} (left open for write by a run that was killed)" in r.stderr
    assert not needs_repair(crash_left_h5)
    line = json.loads(r.stdout.strip().splitlines()[-1])
    assert line["recorded_steps"] == 40
    img = cv2.imread(str(shot))
    assert img.shape == (480, 2 * 480 + 340, 3)
    tip, outside, panel = img[:, :480], img[:, 480:960], img[:, 960:]
    assert tip.mean() > 30 and tip.std() > 15                         # a lit lumen, not a blank frame
    white = (outside.min(axis=2) > 220).sum()
    assert white > 100                                                 # the tube drawn in the outside view
    orange = ((outside[..., 2] > 200) & (outside[..., 1] > 100) & (outside[..., 1] < 180) & (outside[..., 0] < 60))
    assert orange.sum() > 20                                           # its tip marker
    text = (panel.max(axis=2) > 120).sum()
    assert text > 2000                                                 # the status panel has text
    red = (panel[..., 2] > 200) & (panel[..., 1] < 110) & (panel[..., 0] < 100)
    assert red.sum() > 150        # the alarm at 1.2 s: instruction and mode shown in red, and the REC mark
    with SessionReader(rec) as s:
        ins = s.column("instruction")
        assert s.num_steps == 40 and ins[0] == "forward navigation" and ins[-1] == "urgent retraction"
        assert set(s.column("source")) == {"teleop"}
        a = s.column("action")
        assert np.all(a[:20, 0] < 0) and np.all(a[26:36, 0] > 0)      # W held, then S
        assert np.any(a[10:20, 2] > 0)                                  # the stick nudged right
        # the real-time default: gl frames, pipelined (one step old after the reset's frame)
        assert s.attrs["twin_config"]["camera"]["renderer"] == "gl"
        assert s.column("frame_latency_steps").tolist() == [0] + [1] * 39
        # the printed rate is that of the recorded action times
        assert line["step_hz_p5"] == pytest.approx(step_rate(s.column("wall_time"))["step_hz_p5"])


def test_record_key_pauses_and_resumes_into_a_new_episode_that_replays(tmp_path):
    from teleop.sessions.replay import replay_session

    script, rec = tmp_path / "s.json", tmp_path / "r.h5"
    script.write_text(json.dumps({"events": [{"t": 0.0, "key": "w"}, {"t": 0.5, "key": "r"},
                                             {"t": 0.55, "key": "r", "down": False}, {"t": 1.0, "key": "r"}]}))
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "teleop", "--device", "script", "--script", str(script),
                        "--steps", "30", "--record", str(rec)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    with SessionReader(rec) as s:
        assert s.num_episodes == 2
        a, b = s.episode_bounds(0), s.episode_bounds(1)
        assert a == (0, 11) and b[1] - b[0] == 9        # 11 steps, 10 paused, 9 after a reset
        rec_events = [e["data"]["recording"] for e in s.events() if e["kind"] == "recording"]
        assert rec_events == [False, True]
        assert s.episode(1).steps["frame_index"][0] == 0
    assert replay_session(rec, frames=True).ok
