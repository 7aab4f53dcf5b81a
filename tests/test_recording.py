"""Headless recording: the episode plan follows the paper's data (forward and
triggered-retraction episodes, base-table instructions), two workers write two files,
and the summary and masks agree with the loader's split."""

import json
import subprocess
import sys

import numpy as np
import pytest

from teleop.errors import SessionError
from teleop.instructions import BASE_FORWARD_FRAMES, URGENT_RETRACTION
from teleop.recording import FORWARD, TRIGGERED, RecordConfig, plan_episodes
from teleop.sessions.reader import SessionReader


def test_plan_mixes_modes_as_asked_and_draws_base_table_forms():
    plans = plan_episodes(RecordConfig(episodes=40, retract_fraction=0.25, seed=3))
    assert sum(p.kind == TRIGGERED for p in plans) == 10 and sum(p.kind == FORWARD for p in plans) == 30
    assert {p.instruction for p in plans} <= set(BASE_FORWARD_FRAMES)
    assert all(0.15 <= p.trigger_fraction <= 0.85 for p in plans)
    assert plans == plan_episodes(RecordConfig(episodes=40, retract_fraction=0.25, seed=3))
    assert plans != plan_episodes(RecordConfig(episodes=40, retract_fraction=0.25, seed=4))
    # the paper's table weights: "failed recovery" most, "successful recovery" least
    many = [p.instruction for p in plan_episodes(RecordConfig(episodes=2000, seed=0))]
    counts = {k: many.count(k) for k in BASE_FORWARD_FRAMES}
    assert counts["failed recovery navigation"] > counts["normal navigation"] > counts["successful recovery navigation"]


@pytest.mark.parametrize("kw, msg", [({"episodes": 0}, "--episodes"), ({"retract_fraction": 1.5}, "--retract-fraction"),
                                     ({"workers": 0}, "--workers")])
def test_bad_record_options_are_named(kw, msg):
    with pytest.raises(SessionError, match=msg):
        RecordConfig(**kw)


def test_record_command_two_workers(tmp_path):
    out = tmp_path / "rec"
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "record", "--phantom", "stomach", "--episodes", "3",
                        "--retract-fraction", "0.67", "--workers", "2", "--no-frames", "--out", str(out),
                        "--seed", "2", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "recording stomach" in r.stderr                           # the progress bar
    short = json.loads(r.stdout)
    assert short["episodes"] == 3 and short["success_rate"] == 1.0 and len(short["files"]) == 2
    summary = json.loads((out / "stomach_seed2_summary.json").read_text())
    kinds = [e["kind"] for e in summary["episodes"]]
    assert kinds.count(TRIGGERED) == 2
    for e in summary["episodes"]:
        with SessionReader(out / e["file"]) as s:
            ep = s.episode(e["episode_index"])
            ins = ep.steps["instruction"]
            assert ins[0] == e["instruction"] and ep.length == e["steps"]
            if e["kind"] == TRIGGERED:
                k = e["triggered_at_step"]
                # rows k - 1 and k see nearly the same view (one advance step apart), with
                # opposite axial intent: intent aliasing
                assert set(ins[:k]) == {e["instruction"]} and set(ins[k:]) == {URGENT_RETRACTION}
                assert np.linalg.norm(ep.steps["tip_pos"][k - 1] - ep.steps["tip_pos"][k - 2]) < 0.01
                assert ep.steps["action"][k - 1, 0] < 0 < ep.steps["action"][k + 5, 0]
            else:
                assert set(ins) == {e["instruction"]}
    names = sorted(sum(summary["split"].values(), []))
    assert len(names) == 3 and len(set(names)) == 3
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "record", "--phantom", "stomach", "--episodes", "3",
                        "--workers", "2", "--no-frames", "--out", str(out), "--seed", "2"], capture_output=True, text=True)
    assert r.returncode == 2 and "refusing to overwrite" in r.stderr


@pytest.mark.slow
@pytest.mark.parametrize("flags,camera", [([], ("gl", 0)), (["--renderer", "pybullet", "--pipelined"], ("pybullet", 1))],
                         ids=["gl-default", "pybullet-pipelined"])
def test_two_workers_record_with_a_render_process_and_the_parts_replay_exactly(flags, camera, tmp_path):
    """The gl renderer (record's default) and the pipelined twin start a render process in
    each worker (which mp.Pool's daemonic workers could not); the frames replay with the
    renderer that made them."""
    from teleop.sessions.replay import replay_session

    out = tmp_path / "rec"
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "record", "--phantom", "lung", "--episodes", "2",
                        "--max-steps", "40", "--workers", "2", *flags, "--out", str(out), "--json", "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode in (0, 1), r.stderr          # 1: a 40-step demonstration falls short, and is kept
    short = json.loads(r.stdout)
    assert short["episodes"] == 2 and len(short["files"]) == 2
    for name in short["files"]:
        with SessionReader(out / name) as s:
            cfg = s.attrs["twin_config"]["camera"]
            assert 0 < s.num_steps <= 40 and s.has_frames
        assert (cfg["renderer"], cfg["frame_latency_steps"]) == camera
        report = replay_session(out / name, frames=True)
        assert report.ok and report.episodes[0].max_frame_dev == 0.0
