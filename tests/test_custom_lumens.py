"""Users' own lumens, as CAD tools and CT segmentations write them (twin.phantoms.user_like):
straight, S-curves of rising tortuosity, a 35 % stenosis, a bifurcation, swept tubes and
noisy voxel surfaces, the entry capped or open, faces either way, OBJ / binary and ASCII STL
/ PLY, mm and m. Each loads with the scope at rest clear of the wall, and the demonstrator
goes in to every target and back out; a lumen the scope cannot pass, or a mesh open in the
wrong place, is refused up front with one line saying where and why."""

import re

import numpy as np
import pytest

from twin.episode import run_demonstrator_episode
from twin.errors import MeshError
from twin.phantoms import load_custom
from twin.phantoms.user_like import make
from twin.sim import Twin

FAMILY = [  # (shape, style, how it is written)
    ("straight", "cad", dict(fmt="stl")),                                   # binary STL, capped entry
    ("straight", "cad", dict(fmt="stl", ascii=True, cap_entry=False)),      # ASCII STL, open entry
    ("s-curve", "cad", dict(fmt="obj", units="m", flip=True)),              # OBJ in metres, faces inward
    ("s-curve-2", "ct", dict(fmt="ply")),                                   # a noisy voxel surface
    ("s-curve-3", "ct", dict(fmt="stl", cap_entry=False, flip=True)),
    ("stenosis", "cad", dict(fmt="stl")),
    ("bifurcation", "ct", dict(fmt="ply")),                                 # JSON centerline, two targets
]


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))


@pytest.mark.parametrize("shape,style,how", FAMILY, ids=[f"{s}-{st}-{'-'.join(map(str, h.values()))}"
                                                          for s, st, h in FAMILY])
def test_the_demonstrator_goes_in_and_back_out(shape, style, how, tmp_path):
    mesh, centerline = make(shape, style, tmp_path, **how)
    ph = load_custom(mesh, centerline, units=how.get("units", "mm"))
    with Twin(ph, render=False) as twin:
        for seed in range(4):           # seeded resets draw a start bend: none touches the wall
            obs = twin.reset(seed=seed)
            assert obs.contact_force_n == 0.0, f"seed {seed}: {obs.contact_force_n:.2f} N at rest"
            assert twin.sight_lumen().visible
        for target in range(len(ph.targets)):
            r = run_demonstrator_episode(twin, seed=target, options={"target": target})
            assert r.reached_target and r.returned_to_start, (target, r.to_dict())
            assert r.steps_forward + r.steps_back < 600


@pytest.mark.parametrize("shape,why", [
    ("too-narrow", r"the lumen is too narrow for the scope: 4\.\d mm across at 1\d\d mm along branch 'path' "
                   r"\(-?0\.0, -?0\.0, 1\d\d\.\d\) mm; the scope is 5\.0 mm across"),
    ("kink", r"the lumen turns too sharply for the scope: a \d mm turn radius at 10\d mm along branch 'path' "
             r"\(\d+\.\d, -?0\.0, 10\d\.\d\) mm, \d+\.\d mm across; it follows no turn tighter than 13 mm"),
])
def test_a_lumen_the_scope_cannot_pass_is_refused_saying_where(shape, why, tmp_path):
    mesh, centerline = make(shape, "ct", tmp_path)
    with pytest.raises(MeshError, match=f"^{why}$"):
        load_custom(mesh, centerline)


def test_a_target_beyond_the_scopes_reach_is_refused_before_driving(tmp_path):
    import subprocess
    import sys

    from twin.config import ScopeConfig, scope_length_mm

    mesh, centerline = make("long", "cad", tmp_path)          # its target 600-odd mm in
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "demonstrator", "--mesh", str(mesh), "--centerline",
                        str(centerline), "--scope-length-mm", "500", "--out", str(out), "--no-video", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and not out.exists()
    assert re.fullmatch(r"error: target 0 lies 6\d\d mm along the lumen from its entry, and the scope reaches "
                        r"500 mm \(--scope-length-mm; ScopeConfig.working_length_mm\)", r.stderr.strip()), r.stderr
    assert scope_length_mm(ScopeConfig(), "custom") == 1330.0      # a user's lumen: a colonoscope's length
    with Twin(load_custom(mesh, centerline), render=False) as twin:  # which reaches it
        assert twin.layout.tube_length_m > twin.paths[0].project(twin.phantom.targets[0].center)[0]


def test_a_lumen_longer_than_one_pybullet_body_holds_gets_longer_links(tmp_path):
    """PyBullet's createMultiBody keeps 127 links and drops the rest silently: a 1 m lumen's
    tube is built whole in fewer, longer links with the tube's stiffness, mass per mm and
    minimum bend radius kept, and a shorter one link for link as before."""
    import pybullet as pb

    from twin.config import ScopeConfig
    from twin.scope import MAX_LINKS, fit_links, link_count

    ph = load_custom(*make("long-1m", "cad", tmp_path))
    with Twin(ph, render=False) as twin:
        sc, lay = twin.cfg.scope, twin.layout
        assert pb.getNumJoints(twin.body, physicsClientId=twin.client) == link_count(sc, lay.tube_length_m) <= MAX_LINKS
        assert lay.tube_length_m >= twin.paths[0].length + 0.06 - 1e-9       # the whole tube the lumen needs
        base = ScopeConfig()
        f = sc.passive_link_length_mm / base.passive_link_length_mm
        assert 16.0 < sc.passive_link_length_mm <= 20.0
        assert sc.passive_stiffness_nm_per_rad * sc.passive_link_length_mm == pytest.approx(
            base.passive_stiffness_nm_per_rad * base.passive_link_length_mm)            # EI
        assert sc.link_mass_g / sc.passive_link_length_mm == pytest.approx(base.link_mass_g / 16.0)
        assert sc.passive_link_length_mm / sc.passive_joint_limit_deg == pytest.approx(16.0 / 25.0)
    assert fit_links(ScopeConfig(), 0.9) == ScopeConfig()


def test_the_scope_length_follows_the_kind_of_lumen():
    from twin.config import ScopeConfig, scope_length_mm

    assert [scope_length_mm(ScopeConfig(), n) for n in ("colon", "colon-wide", "stomach", "lung")] == \
        [1330.0, 1330.0, 1030.0, 600.0]
    assert scope_length_mm(ScopeConfig(working_length_mm=750.0), "colon") == 750.0


def test_an_opening_in_the_wall_is_refused_saying_where(tmp_path):
    from twin.phantoms.user_like import SHAPES, swept_mesh, write_centerline, write_mesh

    branches = SHAPES["straight"].branches()
    v, f = swept_mesh(branches[0][0], branches[0][1])
    centre = v[f].mean(axis=1)
    hole = (np.abs(centre[:, 2] - 100.0) < 3.0) & (centre[:, 0] > 5.0)      # a window in the side, 100 mm in
    mesh = write_mesh(tmp_path / "holed.stl", v, f[~hole])
    centerline = write_centerline(tmp_path / "holed.csv", branches)
    with pytest.raises(MeshError) as e:
        load_custom(mesh, centerline)
    msg = str(e.value)
    assert re.fullmatch(r"mesh file holed\.stl: not watertight: an opening of \d+ edges around "
                        r"\(\d\.\d, -?\d\.\d, 10\d\.\d\) mm, away from the lumen's entry and ends "
                        r"\(only those may be open\)", msg), msg


def test_a_ct_style_lumen_end_to_end(tmp_path, capsys):
    """docs/twin.md's example: a CT-style mesh -> snapshot -> record -> replay, as a user
    runs it, and the recording read with plain h5py; `bench twin` times the twin in it."""
    import json

    import h5py

    from endolift.cli import main

    mesh, centerline = make("s-curve-2", "ct", tmp_path / "scan")
    lumen = ["--mesh", str(mesh), "--centerline", str(centerline)]
    assert main(["snapshot", *lumen, "--out", str(tmp_path / "snapshot.png")]) == 0
    assert (tmp_path / "snapshot.png").stat().st_size > 20_000
    assert main(["record", *lumen, "--episodes", "2", "--no-frames", "--out", str(tmp_path / "rec"), "--quiet",
                 "--json", "--nice", "0"]) == 0        # in-process: a lowered priority would outlive the test
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["files"] == ["s-curve-2-ct_seed0_part0.h5", "s-curve-2-ct_seed0_part1.h5"]
    assert summary["success_rate"] == 1.0
    session = tmp_path / "rec" / summary["files"][0]
    with h5py.File(session, "r") as f:
        phantom = json.loads(f.attrs["phantom"])
    assert phantom["params"] == {"mesh": str(mesh.resolve()), "centerline": str(centerline.resolve()), "units": "mm"}
    assert main(["replay", str(session)]) == 0
    assert "ok: replay matches the recording" in capsys.readouterr().out
    assert main(["bench", "twin", *lumen, "--steps", "20", "--frames", "2", "--json"]) == 0
    bench = json.loads(capsys.readouterr().out)
    assert bench["phantom"] == phantom["name"] and bench["steps"] == 20 and bench["control_hz_physics"] > 0
    mesh.rename(tmp_path / "moved.stl")          # replay needs the lumen it was recorded in
    assert main(["replay", str(session)]) == 2
    assert capsys.readouterr().err.strip() == (f"error: {session}: recorded in a user's lumen, and its file "
                                               f"{mesh.resolve()} is not here (replay needs the mesh and centerline "
                                               "it was recorded on)")
