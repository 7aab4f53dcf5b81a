"""A recording killed with SIGKILL mid-session leaves a file that opens, holds every
step a reader saw before the kill (every step up to the last flush, at most 20 steps or a
second before it), and still replays exactly; the next `record` into the folder repairs
it, so that plain h5py opens it too."""

import os
import signal
import subprocess
import sys
import time

import h5py
import json
import numpy as np
import pytest

from teleop.sessions.replay import replay_session
from teleop.sessions.reader import SessionReader


def _steps_seen(path) -> int:
    try:
        with SessionReader(path) as r:
            return r.num_steps
    except Exception:           # the file is being created
        return 0


def test_sigkill_mid_recording_keeps_every_flushed_step(tmp_path):
    out = tmp_path / "rec"
    proc = subprocess.Popen([sys.executable, "-m", "endolift.cli", "record", "--phantom", "colon", "--episodes", "3",
                             "--workers", "1", "--out", str(out), "--quiet", "--seed", "5"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    path = out / "colon_seed5_part0.h5"
    seen = 0
    try:
        deadline = time.time() + 240
        while time.time() < deadline and seen < 60:       # watch it as an SWMR reader would
            time.sleep(0.5)
            seen = _steps_seen(path) if path.exists() else 0
        assert seen >= 60, f"recording did not get going: {proc.stderr.read1().decode() if proc.poll() else ''}"
        time.sleep(0.7)                  # kill somewhere between two flushes
        seen = _steps_seen(path)         # the last a reader saw
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    with SessionReader(path) as r:
        assert not r.complete and r.masks() == {}
        n = r.num_steps
        assert n >= seen
        assert np.array_equal(r.column("index"), np.arange(n))        # a whole prefix, no gap
        assert r.frame(n - 1).std() > 5              # the last kept frame is a real image
        episodes = r.num_episodes
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")                        # as robomimic, pandas and HDFView open files
    done = subprocess.run([sys.executable, "-m", "endolift.cli", "record", "--phantom", "colon", "--episodes", "1",
                           "--max-steps", "10", "--no-frames", "--workers", "1", "--out", str(out), "--quiet",
                           "--seed", "6"], capture_output=True, text=True)
    assert f"repaired {path} (left open for write by a run that was killed)" in done.stderr
    assert json.loads((out / "colon_seed6_summary.json").read_text())["repaired"] == [path.name]
    with h5py.File(path, "r") as f:
        assert f["steps/index"].shape == (n,)
    report = replay_session(path)
    assert report.ok and report.max_tip_dev_mm == 0.0
    assert sum(e.steps for e in report.episodes) == n and len(report.episodes) == episodes
