"""The wall the camera sees yields where the scope presses it (`twin.tissue`): at the
contact by the indentation the contact model computes, in both renderers, nowhere else,
without changing the physics, and the same after a restore."""

import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from twin.config import RenderMode, TissueConfig, TwinConfig
from twin.sim import Twin
from twin.tissue import LumenMesh, displacement, falloff, no_dents
from twin.wall_probe import press_tip

PRESS_N = 8.0
YIELDING = TwinConfig(tissue=TissueConfig(visible_dent=True))


def press(tw: Twin, force_n: float = PRESS_N):
    """Bend the tip towards the colon wall, then advance until it presses with `force_n`."""
    obs = press_tip(tw, seed=1, force_n=force_n)
    assert obs.tip_contact_force_n >= force_n, f"the tip never pressed with {force_n} N"
    return obs


@pytest.fixture(scope="module")
def pressed():
    """A pybullet-rendered twin with its tip pressing the wall, and the rigid wall's view of it."""
    with Twin("colon", YIELDING) as tw:
        obs = press(tw)
        eye, rot = tw.tip_pose()
        dents = tw.dents()
        rigid = tw.camera.render(eye, rot)
        yielding = tw.camera.render(eye, rot, dents=dents)
        yield tw, obs, eye, rot, dents, rigid, yielding


def test_falloff_is_whole_at_the_contact_and_gone_at_the_rim():
    assert falloff(np.array([0.0, 0.01, 0.02]), 0.01).tolist() == [1.0, 0.0, 0.0]
    dents = np.array([[0, 0, 0, 0, 0, 1, 2e-3], [1e-3, 0, 0, 0, 0, 1, 1e-3]])
    d = displacement(np.array([[0.0, 0.0, 0.0], [0.05, 0.0, 0.0]]), dents, 0.01)
    assert d[0].tolist() == [0.0, 0.0, 2e-3]         # the deeper of two overlapping dents, not their sum
    assert d[1].tolist() == [0.0, 0.0, 0.0]


def test_the_tiles_are_the_mesh(colon_twin, tmp_path):
    """Every triangle is in one tile, and a tile written undisplaced repeats the mesh's own numbers."""
    mesh = LumenMesh(colon_twin.phantom.mesh_path)
    assert sorted(np.concatenate(mesh.tiles).tolist()) == list(range(len(mesh.faces)))
    mesh.write_tile(3, tmp_path / "t.obj")
    source = set(Path(colon_twin.phantom.mesh_path).read_text().splitlines())
    written = [line for line in (tmp_path / "t.obj").read_text().splitlines() if line[:2] in ("v ", "vt")]
    assert written and all(line in source for line in written)


def test_an_obj_reads_the_same_in_any_face_layout(tmp_path):
    """The project's triangles (read by the regular expression engine) and a user's mixed
    polygons (read line by line) give the same vertices, texture coordinates and fans."""
    head = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
    (tmp_path / "tri.obj").write_text(head + "f 1/1/1 2/2/1 3/3/1\nf 1/1/1 3/3/1 4/4/1\n")
    (tmp_path / "quad.obj").write_text(head + "f 1/1 2/2 3/3 4/4\n")
    (tmp_path / "plain.obj").write_text(head + "f 1 2 3\r\nf 1//1 3//1 4//1\n")
    tri, quad, plain = (LumenMesh(tmp_path / f"{k}.obj") for k in ("tri", "quad", "plain"))
    for m in (quad, plain):
        assert m.faces.tolist() == tri.faces.tolist() == [[0, 1, 2], [0, 2, 3]]
        assert m.vertices.tolist() == tri.vertices.tolist()
    assert quad.face_uv.tolist() == tri.face_uv.tolist() == [[0, 1, 2], [0, 2, 3]]
    assert plain.face_uv.tolist() == [[0, 0, 0], [0, 0, 0]]          # no texture coordinates: the first
    assert tri._lines["v"][1] == "v 1 0 0"


def test_the_drawn_wall_yields_by_the_computed_indentation_at_the_contact(pressed):
    tw, obs, eye, rot, dents, (_, z_rigid), (_, z_yield) = pressed
    cam = tw.camera
    assert obs.tip_contact_force_n >= PRESS_N and obs.wall_indent_mm > 0.5
    # the deepest contact the camera looks at squarely enough to measure it
    rel = dents[:, :3] - eye
    ray = rel / np.linalg.norm(rel, axis=1, keepdims=True)
    facing = np.einsum("ij,ij->i", ray, dents[:, 3:6])
    seen = (rel @ rot[:, 2] > cam.cfg.near_mm * 1e-3) & (facing > 0.5)
    k = np.flatnonzero(seen)[np.argmax(dents[seen, 6])]
    assert dents[k, 6] > 0.2e-3
    x, y, z = rot.T @ rel[k]
    j = int(x / z * cam.focal_px + cam.cfg.width_px / 2)
    i = int(y / z * cam.focal_px + cam.cfg.height_px / 2)
    measured = z_yield[i, j] - z_rigid[i, j]
    # the wall at the contact moved by its indentation along the push (the deepest of the press's
    # overlapping dents there): along this pixel's ray that is (shift . push) / (ray . push), on
    # the optical axis times (ray . forward)
    shift = displacement(dents[k:k + 1, :3], dents, tw.cfg.tissue.dent_radius_mm * 1e-3)[0]
    assert np.linalg.norm(shift) >= dents[k, 6] * (1 - 1e-9)
    expected = (shift @ dents[k, 3:6]) / facing[k] * (ray[k] @ rot[:, 2])
    assert measured == pytest.approx(expected, rel=0.2)


def touch(tw: Twin):
    """Bend the tip slowly against the colon wall until it touches (0.3 N): the patch
    covers part of the view."""
    obs = tw.reset(seed=1)
    for _ in range(30):
        obs = tw.step([-50.0, 0.0, 0.0], render=False)
    for _ in range(150):
        obs = tw.step([0.0, 30.0, 0.0], render=False)
        if obs.tip_contact_force_n > 0.3:
            return obs
    raise AssertionError("the tip never touched the wall")


def wall_points(cam, eye, rot, z):
    """Each pixel's wall point [H, W, 3] from a depth map (0 where the ray escapes)."""
    z = np.where(np.isfinite(z), z, 0.0)
    return eye + (rot[:, 0] * (cam._rx * z)[..., None] + rot[:, 1] * (cam._ry * z)[..., None]
                  + rot[:, 2] * z[..., None])


def test_the_view_changes_where_the_contact_is_and_nowhere_else(pressed):
    tw = pressed[0]
    touch(tw)
    cam, radius = tw.camera, tw.cfg.tissue.dent_radius_mm * 1e-3
    eye, rot = tw.tip_pose()
    dents = tw.dents()
    rgb_rigid, z_rigid = cam.render(eye, rot)
    rgb_yield, z_yield = cam.render(eye, rot, dents=dents)
    # the patch reaches as far as the triangles with a displaced corner (the radius plus an edge)
    mesh = LumenMesh(tw.phantom.mesh_path)
    corners = mesh.vertices[mesh.faces]
    moved = (np.min([np.linalg.norm(corners - d[:3], axis=2) for d in dents], axis=0) < radius).any(1)
    reach = radius + np.linalg.norm(corners[moved] - np.roll(corners[moved], 1, axis=1), axis=2).max()
    # a pixel sees the patch when its wall point, rigid or yielding, lies within that reach; the
    # shading blurs the depth over a few pixels around it
    sees = np.zeros(z_rigid.shape, bool)
    for z in (z_rigid, z_yield):
        near = np.min([np.linalg.norm(wall_points(cam, eye, rot, z) - d[:3], axis=2) for d in dents], axis=0)
        sees |= np.isfinite(z) & (near < reach)
    blur = int(np.ceil(3 * cam.cfg.normal_smoothing_px)) + 1
    sees = cv2.dilate(sees.astype(np.uint8), np.ones((2 * blur + 1, 2 * blur + 1), np.uint8)) > 0
    changed = np.abs(rgb_yield.astype(int) - rgb_rigid).max(2) > 0
    assert changed.sum() > 10_000                        # the touch shows ...
    assert (~sees).sum() > 5000 and not changed[~sees].any()       # ... and nothing else moved


def test_both_renderers_draw_the_same_dent(pressed):
    """The gl renderer (in its render process) dents the wall as PyBullet's does."""
    tw, _, _, _, _, (rgb_rigid, _), (rgb_yield, _) = pressed
    cfg = RenderMode(renderer="gl", visible_dent=True).applied(TwinConfig())
    with Twin("colon", cfg) as gl:
        press(gl)
        rgb_gl = gl.render_frame()
    moved = np.abs(rgb_yield.astype(float) - rgb_rigid).mean()
    assert moved > 1.0
    assert np.abs(rgb_gl.astype(float) - rgb_yield).mean() < 0.1 * moved


def test_a_yielding_wall_changes_the_frames_not_the_physics():
    runs = []
    for cfg in (YIELDING, TwinConfig()):
        with Twin("colon", cfg) as tw:
            obs = press(tw)
            runs.append((tw.get_state(), tw.render_frame(), len(tw.dents())))
    (s_on, f_on, n_on), (s_off, f_off, n_off) = runs
    assert np.array_equal(s_on, s_off)
    assert n_on > 0 and n_off == 0
    assert not np.array_equal(f_on, f_off)


def test_a_restored_state_shows_its_dent(pressed):
    tw = pressed[0]
    press(tw)
    before = tw.render_frame()
    saved = tw.snapshot()
    for _ in range(10):
        tw.step([60.0, 0.0, 0.0], render=False)       # pull off the wall
    assert len(tw.dents()) < len(pressed[4])
    assert np.array_equal(tw.restore(saved).rgb, before)


def test_sessions_from_before_the_yielding_wall_replay_with_a_rigid_one():
    old = dataclasses.asdict(TwinConfig())
    del old["tissue"]
    assert TwinConfig.from_dict(old).tissue == TissueConfig.before_dents()
    assert TwinConfig.from_dict(dataclasses.asdict(YIELDING)).tissue == YIELDING.tissue
    assert len(no_dents()) == 0


@pytest.mark.slow
def test_a_session_recorded_with_a_yielding_wall_says_so_and_replays_exactly(tmp_path):
    import json
    import subprocess
    import sys

    import h5py

    out = tmp_path / "rec"
    cli = [sys.executable, "-m", "endolift.cli"]
    r = subprocess.run(cli + ["record", "--phantom", "lung", "--episodes", "1", "--max-steps", "120",
                              "--workers", "1", "--yielding-wall", "--out", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode in (0, 1), r.stderr          # 1: the 120-step demonstration fell short, and is kept
    (session,) = out.glob("lung_seed0_part*.h5")
    with h5py.File(session, "r") as f:
        assert json.loads(f.attrs["twin_config"])["tissue"]["visible_dent"] is True
    r = subprocess.run(cli + ["replay", str(session), "--frames", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["ok"] and report["episodes"][0]["max_frame_dev"] == 0.0
