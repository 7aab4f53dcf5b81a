"""Replay: twin sessions replay with zero deviation; a changed action is caught at the
step it was changed; the CLI exits non-zero past --tolerance; the pytest plugin turns a
folder of sessions into one test per file with a readable failure."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import pytest

from sessions import TRIGGERED, plan, record_short
from teleop.errors import SessionError
from teleop.sessions.replay import replay_session

ROOT = Path(__file__).resolve().parents[1]
COLON = ROOT / "recordings" / "colon_seed1_part0.h5"


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "endolift.cli", *args], capture_output=True, text=True)


@pytest.fixture(scope="module")
def lung_session(tmp_path_factory):
    from twin.sim import Twin

    path = tmp_path_factory.mktemp("replay") / "lung.h5"
    with Twin("lung", render=False) as twin:
        record_short(twin, path, [plan(0, 11), plan(1, 12, TRIGGERED, trigger_fraction=0.1)], max_steps=60,
                     frames=False)
    return path


def test_a_twin_session_replays_with_zero_deviation(lung_session):
    report = replay_session(lung_session)
    assert report.ok and report.max_tip_dev_mm == 0.0 and report.max_bend_dev_deg == 0.0
    assert report.episodes[0].steps == 60 and report.episodes[1].steps > 10
    # one episode on its own (a fresh twin, no history) replays just as exactly
    alone = replay_session(lung_session, episodes=[1])
    assert alone.ok and alone.max_tip_dev_mm == 0.0 and alone.episodes[0].episode == 1


def _tamper(src, dst, row, delta=(-30.0, 40.0, 0.0)):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        f["steps/action"][row] = f["steps/action"][row] + delta
    return dst


def test_a_changed_action_is_caught_at_its_step(lung_session, tmp_path):
    bad = _tamper(lung_session, tmp_path / "bad.h5", row=17)
    report = replay_session(bad)
    d = report.first_drift
    assert not report.ok and d.episode == 0 and d.step == 17 and d.quantity in ("tip position", "bend")
    assert report.max_tip_dev_mm > 0.1
    # within a generous tolerance the same file passes
    assert replay_session(bad, tolerance_mm=50.0, bend_tolerance_deg=90.0).ok


def test_cli_replay_json_and_exit_status(tmp_path):
    r = _cli("replay", str(COLON), "--json", "--quiet")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["ok"] and d["max_tip_dev_mm"] == 0.0 and d["steps"] > 100 and len(d["episodes"]) == 2
    bad = _tamper(COLON, tmp_path / "colon_bad.h5", row=30)
    r = _cli("replay", str(bad), "--json", "--quiet", "--tolerance", "0.01")
    assert r.returncode == 1
    d = json.loads(r.stdout)
    assert d["max_tip_dev_mm"] > 0.01 and "step 30" in d["first_drift"]
    r = _cli("replay", str(tmp_path / "missing.h5"))
    assert r.returncode == 2 and r.stderr.strip().startswith("error:") and "does not exist" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_frames_replay_pixel_for_pixel(tmp_path):
    # recorded here as recordings/colon_teleop_frames.h5 was made (scripts/make_recordings.sh)
    path = tmp_path / "frames.h5"
    r = _cli("teleop", "--phantom", "colon", "--device", "script", "--script",
             str(ROOT / "docs/examples/teleop_script.json"), "--steps", "4", "--record", str(path))
    assert r.returncode == 0, r.stderr[-2000:]
    report = replay_session(path, frames=True)
    assert report.ok and report.episodes[0].max_frame_dev == 0.0 and report.episodes[0].steps == 4


def test_frames_recorded_on_another_cpu_type_replay_to_a_grey_level():
    # recordings/ comes from an AVX2 machine; llvmpipe compiles its rasteriser per CPU
    path = ROOT / "recordings" / "colon_teleop_frames.h5"
    report = replay_session(path, frames=True, frame_tolerance=1.0)
    assert report.ok and report.episodes[0].max_frame_dev <= 1.0 and report.to_dict()["frame_tolerance"] == 1.0
    strict = replay_session(path, frames=True)
    assert strict.ok == (strict.episodes[0].max_frame_dev == 0.0)
    if not strict.ok:
        assert strict.first_drift.describe() == (f"episode 0, step {strict.first_drift.step}: frame drifted 1 grey "
                                                 "levels from the recording (tolerance 0 grey levels)")


def test_replay_refuses_a_session_recorded_on_another_wall(lung_session, tmp_path):
    other = tmp_path / "other_wall.h5"
    shutil.copy(lung_session, other)
    with h5py.File(other, "r+") as f:
        ph = json.loads(f.attrs["phantom"])
        ph["mesh_sha256"] = "0" * 64
        f.attrs["phantom"] = json.dumps(ph)
    with pytest.raises(SessionError, match="not the mesh the session was recorded on"):
        replay_session(other)


def test_pytest_plugin_makes_one_test_per_session_with_a_readable_failure(pytester, lung_session):
    suite = pytester.mkdir("sessions")
    shutil.copy(lung_session, suite / "good.h5")
    _tamper(lung_session, suite / "drifted.h5", row=9)
    pytester.makeini("[pytest]\nreplay_sessions = sessions\n")
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*drifted.h5: episode 0, step 9: * drifted * mm from the recording*"])
