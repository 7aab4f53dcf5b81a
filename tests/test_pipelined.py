"""The pipelined twin: frames rendered in their own process while the physics steps,
one control step late, recorded as such and replayed exactly."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import h5py
import numpy as np
import pytest

from sessions import plan, record_short
from teleop.sessions.replay import replay_session
from twin.calibration import default_config
from twin.config import RenderMode
from twin.demonstrator import Demonstrator
from twin.sim import Twin
from twin.mode import Mode

PIPELINED = RenderMode(frame_latency_steps=1).applied(default_config())


def _drive(twin: Twin, steps: int, render_at=lambda k: True):
    obs = twin.reset(seed=2)
    demonstrator = Demonstrator.for_twin(twin)
    seen = [obs]
    for k in range(steps):
        obs = twin.step(demonstrator.act(obs, Mode.ADVANCE), render=render_at(k))
        seen.append(obs)
    return seen


@pytest.fixture(scope="module")
def synchronous_run():
    with Twin("colon") as twin:
        return _drive(twin, 12)


def test_pipelined_frames_are_the_synchronous_frames_one_step_late(synchronous_run):
    with Twin("colon", PIPELINED) as twin:
        piped = _drive(twin, 12)
    sync = synchronous_run
    # the physics is the same to the bit: the frame is only looked at, never fed back
    assert all(np.array_equal(a.tip_pos_m, b.tip_pos_m) for a, b in zip(sync, piped))
    assert [o.frame_latency_steps for o in sync] == [0] * 13
    assert [o.frame_latency_steps for o in piped] == [0] + [1] * 12
    assert np.array_equal(piped[0].rgb, sync[0].rgb)                  # reset: the frame of this pose
    for k in range(1, 13):                                            # step k shows the pose of step k - 1
        assert np.array_equal(piped[k].rgb, sync[k - 1].rgb), k
    assert not np.array_equal(sync[12].rgb, sync[11].rgb)             # the scope moved: a real shift


def test_a_pipelined_step_after_one_without_a_frame_shows_the_pose_before_it(synchronous_run):
    with Twin("colon", PIPELINED) as twin:
        piped = _drive(twin, 8, render_at=lambda k: k not in (3, 4))
    assert piped[4].rgb is None and piped[5].rgb is None
    assert piped[6].frame_latency_steps == 1 and np.array_equal(piped[6].rgb, synchronous_run[5].rgb)
    assert np.array_equal(piped[7].rgb, synchronous_run[6].rgb)


def test_restore_gives_the_frame_of_the_restored_pose_at_once(synchronous_run):
    with Twin("colon", PIPELINED) as twin:
        obs = twin.reset(seed=2)
        demonstrator = Demonstrator.for_twin(twin)
        for _ in range(3):
            obs = twin.step(demonstrator.act(obs, Mode.ADVANCE))
        state = twin.snapshot()
        twin.step([-40, 0, 0])
        back = twin.restore(state)
    assert back.frame_latency_steps == 0 and np.array_equal(back.rgb, synchronous_run[3].rgb)


def test_a_pipelined_session_records_the_frame_age_and_replays_exactly(tmp_path):
    path = tmp_path / "piped.h5"
    with Twin("colon", PIPELINED) as twin:
        record_short(twin, path, [plan(0, 5)], max_steps=25)
    with h5py.File(path, "r") as f:                  # as anyone opens it
        age = f["steps/frame_latency_steps"][:]
        assert json.loads(f.attrs["twin_config"])["camera"]["frame_latency_steps"] == 1
        assert tuple(map(int, f.attrs["format_version"].split("."))) >= (1, 3)   # the frame age came in 1.3
        rgb = f["steps/rgb"]
        assert np.array_equal(rgb[0], rgb[1])       # the first two rows show the same (start) pose
    assert age.tolist() == [0] + [1] * 24
    report = replay_session(path, frames=True)
    assert report.ok and report.episodes[0].max_frame_dev == 0.0 and report.episodes[0].max_tip_dev_mm == 0.0


def test_bench_twin_reports_the_pipelined_rate_and_frame_age():
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "bench", "twin", "--steps", "20", "--frames", "2",
                        "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["control_hz_pipelined"] > 0 and d["control_hz_render480"] > 0
    assert d["frame_latency_steps_pipelined"] == 1


def test_frame_latency_other_than_zero_or_one_is_refused():
    with pytest.raises(ValueError, match="frame_latency_steps must be 0 .* or 1 .*, got 2"):
        RenderMode(frame_latency_steps=2).applied(default_config())


GL = RenderMode(renderer="gl").applied(default_config())


def test_the_gl_renderer_draws_the_pybullet_frames_to_a_fraction_of_a_grey_level(synchronous_run):
    with Twin("colon", GL) as twin:
        gl = _drive(twin, 12)
        assert twin.renderer_name == "gl"
    diff = np.stack([np.abs(a.rgb.astype(int) - b.rgb) for a, b in zip(synchronous_run, gl)])
    assert all(np.array_equal(a.tip_pos_m, b.tip_pos_m) for a, b in zip(synchronous_run, gl))
    assert diff.mean() < 0.1 and np.percentile(diff, 99.9) <= 8


def test_pipelined_gl_frames_are_the_synchronous_gl_frames_one_step_late():
    with Twin("colon", GL) as twin:
        sync = _drive(twin, 6)
    with Twin("colon", RenderMode(1, "gl").applied(default_config())) as twin:
        piped = _drive(twin, 6)
    assert [o.frame_latency_steps for o in piped] == [0] + [1] * 6
    for k in range(1, 7):
        assert np.array_equal(piped[k].rgb, sync[k - 1].rgb), k


def test_the_gl_renderer_draws_the_scope_where_the_shaft_is_in_view():
    """A camera held where the tip was 25 steps ago looks along the shaft: PyBullet draws
    its capsules (as debug hulls), and the gl renderer draws the scope over most of the
    same pixels (as a dark sheath)."""
    from twin.render_process import RenderProcess, ScopePlacement
    from twin.scope import segment_poses

    with Twin("colon") as twin:
        twin.reset(seed=0)
        for _ in range(5):
            twin.step([-40, 0, 0], render=False)
        behind = twin.tip_pose()
        poses = {"before": segment_poses(twin.client, twin.body, twin.layout)}
        lumen = {"pybullet": twin.camera.render(*behind)[0]}
        for _ in range(25):
            twin.step([-40, 0, 0], render=False)
        poses["after"] = segment_poses(twin.client, twin.body, twin.layout)
        shaft = {"pybullet": twin.camera.render(*behind)[0]}
        placement = ScopePlacement(twin.cfg.scope, tuple(twin.base_pos), tuple(twin.base_quat), twin._tube_m)
        gl = RenderProcess(twin.phantom, GL.camera, placement)
        try:
            for when, out in (("before", lumen), ("after", shaft)):
                gl.submit(*behind, poses[when])
                out["gl"] = gl.collect()
        finally:
            gl.close()

    def scope_pixels(name):
        return np.abs(shaft[name].astype(int) - lumen[name]).max(-1) > 12
    pb_scope, gl_scope = scope_pixels("pybullet"), scope_pixels("gl")
    assert pb_scope.mean() > 0.05 and gl_scope.mean() > 0.05
    # PyBullet draws hulls a little fatter than the capsules
    assert (pb_scope & gl_scope).sum() / (pb_scope | gl_scope).sum() > 0.45


def test_the_gl_renderer_skips_only_capsules_wholly_behind_the_camera():
    from twin.gl_renderer import _in_front
    from twin.quiet import pybullet as pb

    view = pb.computeViewMatrix([0, 0, 0], [1, 0, 0], [0, 0, 1])         # looking along +x
    along_x = (0.0, math.sin(math.pi / 4), 0.0, math.cos(math.pi / 4))   # a capsule's z axis turned to +x
    poses = np.array([(-0.05, 0, 0, *along_x),      # behind, 10 mm long: ends 40 mm behind the lens
                      (0.01, 0, 0, *along_x),       # ahead
                      (-0.005, 0, 0, *along_x),     # reaches past the lens
                      (-0.03, 0.5, 0, 0, 0, 0, 1)])  # behind, off to the side, standing up
    reach = np.array([(0.005, 0.0075)] * 4)          # 10 mm long, 2.5 mm radius
    assert _in_front(view, poses, reach).tolist() == [1, 2]


def test_pybullet_and_gl_twins_live_in_one_process():
    """Each renderer keeps its own EGL context: PyBullet's plugin makes its context current
    once and relies on that, so a gl twin made or closed beside it must leave it current."""
    with Twin("colon") as pb_twin:
        before = pb_twin.render_frame()
        gl_twin = Twin("colon", GL)
        gl_frame = gl_twin.render_frame()
        assert np.array_equal(pb_twin.render_frame(), before)
        gl_twin.close()
        with Twin("colon") as other, Twin("colon", GL) as gl_again:
            assert np.array_equal(other.render_frame(), before)
            assert np.array_equal(gl_again.render_frame(), gl_frame)
        assert np.array_equal(pb_twin.render_frame(), before)
