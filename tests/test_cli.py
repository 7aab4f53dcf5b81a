"""The CLI: snapshot writes the picture, bench prints JSON, bad input is one line."""

import json
import subprocess
import sys

import cv2
import pytest

from endolift.cli import main


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "endolift.cli", *args], capture_output=True, text=True)


def test_snapshot_writes_tip_view_beside_outside_view(tmp_path):
    out = tmp_path / "snap.png"
    assert main(["snapshot", "--phantom", "lung", "--out", str(out), "--fraction", "0.4"]) == 0
    img = cv2.imread(str(out))
    assert img.shape[1] == 960 and img.shape[0] > 480
    tip, outside = img[:480, :480], img[:480, 480:]
    assert tip.mean() > 30 and outside.mean() > 20


def test_bench_twin_prints_one_json_object():
    r = _cli("bench", "twin", "--phantom", "lung", "--steps", "40", "--frames", "5", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    for key in ("control_hz_render480", "control_hz_physics", "render_ms_480", "render_ms_480_pressed_rigid",
                "render_ms_480_pressed_yielding"):
        assert d[key] > 0
    assert d["renderer"] == "egl" and d["frame_latency_steps_pipelined"] == 1
    assert d["pressed_contacts"] > 0        # the tip was on the wall when the yielding frames were timed


def test_the_demonstrator_command_runs_it_and_writes_summary(tmp_path):
    r = _cli("demonstrator", "--phantom", "lung", "--out", str(tmp_path), "--no-video", "--json", "--quiet")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["success"] is True and d["outcome"] == "back at start" and d["reached_target"]
    assert json.loads((tmp_path / "summary.json").read_text())["steps_back"] == d["steps_back"]
    old = _cli("expert", "--help")            # the old name is an alias that says what it is
    assert old.returncode == 0 and "the demonstrator (the scripted driver" in old.stdout


def test_snapshot_and_demonstrator_draw_a_moving_wall(tmp_path):
    """--motion alone takes the gl renderer (which draws the moving wall); PyBullet's, named, is refused."""
    shots = {}
    for name, flags in (("still", ["--renderer", "gl"]), ("breathing", ["--motion", "breathing"])):
        shots[name] = tmp_path / f"{name}.png"
        r = _cli("snapshot", "--phantom", "lung", "--fraction", "0.4", "--out", str(shots[name]), *flags)
        assert r.returncode == 0, r.stderr
    still, moving = (cv2.imread(str(shots[k]))[:480, :480].astype(int) for k in ("still", "breathing"))
    assert abs(moving - still).mean() > 1.0
    r = _cli("demonstrator", "--phantom", "lung", "--motion", "breathing", "--max-steps", "40", "--out",
             str(tmp_path / "demo"), "--json", "--quiet")
    d = json.loads(r.stdout)
    assert d["motion"] == "breathing" and d["yielding_wall"] is False and d["steps_forward"] == 40
    video = cv2.VideoCapture(d["video"])
    assert int(video.get(cv2.CAP_PROP_FRAME_COUNT)) >= 40
    r = _cli("snapshot", "--phantom", "lung", "--motion", "breathing", "--renderer", "pybullet", "--out",
             str(tmp_path / "x.png"))
    assert r.returncode == 2 and r.stderr.strip().startswith("error: wall motion needs the gl renderer")


def test_unknown_phantom_is_one_line_without_traceback(tmp_path):
    r = _cli("snapshot", "--phantom", "pancreas", "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2
    assert r.stderr.strip() == "error: unknown phantom 'pancreas' (choose one of: colon, colon-wide, lung, stomach)"
    assert "Traceback" not in r.stderr


def test_missing_mesh_is_one_line(tmp_path):
    (tmp_path / "c.csv").write_text("0,0,0\n0,0,10\n")
    r = _cli("snapshot", "--mesh", str(tmp_path / "none.stl"), "--centerline", str(tmp_path / "c.csv"),
             "--out", str(tmp_path / "x.png"))
    assert r.returncode == 2
    assert r.stderr.strip().startswith("error: mesh file not found")
    assert len(r.stderr.strip().splitlines()) == 1


def test_bench_record_prints_the_write_rate_as_json():
    r = _cli("bench", "record", "--steps", "40", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["frames_per_s"] > 0 and d["mb_per_min"] > 0 and d["steps"] == 40
    assert 100 < d["frame_kb"] < 691.2         # compressed, but a real frame


@pytest.mark.slow
def test_bench_record_episodes_times_record_itself_with_each_renderer():
    r = _cli("bench", "record", "--episodes", "1", "--phantom", "lung", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    steps = {d[k]["steps"] for k in ("pybullet", "gl", "gl_pipelined")}
    assert len(steps) == 1 and steps.pop() > 50                 # the same episode recorded three ways
    assert all(d[k]["steps_per_s"] > 0 and d[k]["steps_per_cpu_s"] > 0 for k in ("pybullet", "gl", "gl_pipelined"))


def test_paraphrase_cotraining_outside_the_base_stage_is_one_line(tmp_path):
    r = _cli("train", "--data", str(tmp_path), "--out", str(tmp_path / "run"), "--stage", "condition",
             "--init", str(tmp_path), "--paraphrase-fraction", "0.5")
    assert r.returncode == 2 and not (tmp_path / "run").exists()
    assert r.stderr.strip() == ("error: --paraphrase-fraction is for the base stage; conditioning shows "
                                "paraphrases with --anchor-fraction")


def test_batch_jobs_lower_their_priority_and_refuse_to_raise_it(tmp_path):
    code = ("import os; from teleop.pacing import BATCH_NICE, lower_priority; "
            "before = os.nice(0); lower_priority(BATCH_NICE); print(before, os.nice(0))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    before, after = map(int, r.stdout.split())
    assert r.returncode == 0 and after == min(before + 10, 19), r.stderr    # whatever the runner's own level
    for cmd in (["record", "--episodes", "1", "--out", str(tmp_path / "rec")],
                ["eval", "closed-loop", "--trials", "1", "--out", str(tmp_path / "cl")]):
        r = _cli(*cmd, "--nice", "-5")
        assert r.returncode == 2
        assert r.stderr.strip() == "error: --nice must be 0 or more (a higher priority needs privileges), got -5"
    assert not any(tmp_path.iterdir())                 # refused before anything was made
