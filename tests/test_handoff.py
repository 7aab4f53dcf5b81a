"""The hand-off demo end to end with its policy, the shipped one's distilled student
(lockstep, so it is reproducible): operator drive, hand-off, a speech trigger through
the supervisor, retraction; the session, the ex-vivo table computed from it, the video and the
timeline. And the checkpoint errors of the demo's command line."""

import json
import shutil

import cv2
import numpy as np
import pytest

from endolift.cli import main
from endolift.runtime.handoff import HandoffConfig, TriggerPlan, handoff_rows, run_handoff
from endolift.policy import REALTIME, SHIPPED, Policy
from endolift.runtime.timeline import timeline_figure
from endolift.runtime.trigger_report import format_table, trigger_report
from teleop.sessions.contact_sheet import steps_sheet
from teleop.sessions.reader import SessionReader
from teleop.sessions.video import session_video
from teleop.supervision import SPEECH


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("handoff")
    cfg = HandoffConfig(operator_s=1.0, triggers=(TriggerPlan(SPEECH, 1.5, utterance="stop, pull back"),),
                        retract_timeout_s=20.0, max_s=40.0, realtime=False)
    report = run_handoff(cfg, Policy.shipped(realtime=True), out)        # the policy the demo plans with
    return out, report


def test_the_scenario_hands_off_switches_and_retracts(demo):
    out, rep = demo
    with SessionReader(out / "handoff.h5") as r:
        assert r.complete and r.has_frames
        source, mode = r.column("source"), r.column("mode")
        kinds = [e["kind"] for e in r.events()]
    assert source[0] == "teleop" and source[-1] == "policy"
    k = rep["handoff_step"]
    assert source[k - 1] == "teleop" and source[k] == "policy" and set(source[k:]) == {"policy"}
    assert kinds.index("handoff") < kinds.index("speech") < len(kinds) - 1
    assert mode[-1] == "retract" and rep["outcome"] == "all planned retractions done"
    assert rep["trials"] == 1 and rep["retractions"][0]["retracted"] and rep["success"]
    # speech stage 1 acts 0.3 s after the onset; the standby chunk retracts at once
    assert rep["trigger_to_switch_ms"] == pytest.approx(300.0)
    assert rep["switch_to_first_retract_steps_stats"]["max"] <= 2
    assert rep["advance_steps_after_switch"] == 0 and rep["human_takeovers"] == 0 and rep["faults"] == 0
    assert rep["post_trigger_retract"] == rep["post_trigger_axial_dominant"] > 0
    policy_steps = int((source == "policy").sum())
    assert policy_steps // 8 - 1 <= rep["plans"] <= policy_steps // 8 + 2 and rep["control_steps"] == len(source)
    assert json.loads((out / "handoff_report.json").read_text())["success"] is True
    lines = format_table(rep).splitlines()
    assert lines[2].startswith("Trial success") and "1/1" in lines[2]


def test_the_table_is_computed_from_the_file_alone(demo):
    out, rep = demo
    again = trigger_report(out / "handoff.h5")
    for key in ("success", "trigger_to_switch_ms", "post_trigger_retract", "bending_active_pre", "control_steps"):
        assert again[key] == rep[key]


def test_video_and_timeline_show_the_session(demo):
    out, rep = demo
    video = session_video(out / "handoff.h5", out / "handoff.mp4", progress=False)
    cap = cv2.VideoCapture(str(video))
    frames = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    ok, first = cap.read()
    cap.release()
    assert ok and first.shape == (480 + 96, 480, 3) and frames == rep["control_steps"]
    rows = handoff_rows(rep)
    assert rows[0] == rep["handoff_step"] - 1 and rep["switches"][0]["step"] in rows
    sheet = cv2.imread(str(steps_sheet(out / "handoff.h5", rows, out / "sheet.png")))
    assert sheet.shape[1] == 240 * len(rows)
    png = timeline_figure(out / "handoff.h5", out / "vitals.csv", out / "timeline.png")
    img = cv2.imread(str(png))
    assert img is not None and img.shape[1] > 1000 and img.std() > 10


def _err(capsys, *argv):
    rc = main(list(argv))
    return rc, capsys.readouterr().err.strip().splitlines()


def test_bad_checkpoints_are_one_line_errors(tmp_path, capsys):
    base = ["handoff", "--headless", "--out", str(tmp_path / "o")]
    rc, err = _err(capsys, *base, "--checkpoint", str(tmp_path / "missing"))
    assert rc == 2 and err == [f"error: policy folder {tmp_path / 'missing'} does not exist"]
    bad = tmp_path / "corrupt"
    shutil.copytree(SHIPPED, bad)
    (bad / "model.pt").write_bytes(b"not a checkpoint")
    rc, err = _err(capsys, *base, "--checkpoint", str(bad))
    assert rc == 2 and len(err) == 1 and "model.pt is corrupt" in err[0]
    (bad / "config.json").write_text("{")
    rc, err = _err(capsys, *base, "--checkpoint", str(bad))
    assert rc == 2 and len(err) == 1 and "config.json is not a policy config" in err[0]
    rc, err = _err(capsys, *base, "--variant", "no-vtl")          # the demo plans with the distilled student
    assert rc == 2 and err == [f"error: checkpoint {REALTIME} is a 'endolift' policy, expected 'no-vtl'"]
    assert not (tmp_path / "o").exists()          # nothing was started


def test_an_existing_demo_is_not_overwritten(demo, capsys):
    out, _ = demo
    size = (out / "handoff.h5").stat().st_size
    rc, err = _err(capsys, "handoff", "--headless", "--lockstep", "--out", str(out))
    assert rc == 2 and "exists; refusing to overwrite" in err[-1]
    assert (out / "handoff.h5").stat().st_size == size
    assert np.isfinite(size)


def test_teleop_hands_off_to_the_policy_and_takes_over(tmp_path, capsys):
    script = tmp_path / "drive.json"
    script.write_text(json.dumps({"events": [
        {"t": 0.0, "key": "w", "down": True}, {"t": 0.5, "key": "w", "down": False},
        {"t": 0.55, "key": "p"}, {"t": 0.6, "key": "p", "down": False},
        {"t": 1.5, "key": "v"}, {"t": 1.55, "key": "v", "down": False},
        {"t": 2.5, "key": "s", "down": True}, {"t": 2.75, "key": "s", "down": False}]}))
    rec = tmp_path / "t.h5"
    assert main(["teleop", "--device", "script", "--script", str(script), "--autopilot", "policy",
                 "--steps", "60", "--record", str(rec)]) == 0
    with SessionReader(rec) as r:
        source, takeover = r.column("source"), r.column("human_takeover")
        kinds = [e["kind"] for e in r.events()]
    assert source[10] == "teleop" and source[20] == "policy" and source[-1] == "teleop"
    assert takeover.sum() == 1 and source[int(np.flatnonzero(takeover)[0]) - 1] == "policy"
    # V went through the supervisor's speech path before the switch
    assert kinds.index("handoff") < kinds.index("speech") < kinds.index("takeover")
    assert "instruction" in kinds[kinds.index("speech"):]
    assert main(["teleop", "--device", "script", "--script", str(script), "--autopilot", "nobody",
                 "--steps", "5"]) == 2
    assert "unknown autopilot 'nobody'" in capsys.readouterr().err
