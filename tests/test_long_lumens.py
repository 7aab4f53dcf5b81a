"""Long, tortuous lumens written by methods other than the project's generator
(tests/long_lumens.py: a spline swept on rotation-minimising frames as binary STL in
metres, and a chain of flexure arcs as an OBJ of quads in mm): paths of 1 m and more, 59
to 66 degrees off the entry axis, stenosed to 60 % of the radius. The scope is built long
enough in one PyBullet body (longer links past 912 mm of tube), and the demonstrator goes
to the far end and back out."""

import numpy as np
import pytest

from long_lumens import arc_tube, off_axis_deg, spline_tube
from twin.episode import run_demonstrator_episode
from twin.phantoms import load_custom
from twin.scope import MAX_LINKS, link_count
from twin.sim import Twin


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))


def _family(name, tmp_path):
    """(the lumen as loaded, its path [N, 3] mm, the radius column of its centerline file)"""
    if name.startswith("spline"):
        mesh, cl, path = spline_tube(tmp_path, seed=int(name[-1]))
        return load_custom(mesh, cl, units="m"), path, np.loadtxt(cl, delimiter=",", skiprows=1)[:, 3]
    mesh, cl, path = arc_tube(tmp_path)
    return load_custom(mesh, cl, units="mm"), path, np.loadtxt(cl, delimiter=",")[:, 3]


@pytest.mark.parametrize("name", ["spline-0", "arcs"])
def test_the_families_are_as_long_and_tortuous_as_stated(name, tmp_path):
    ph, path, radius = _family(name, tmp_path)
    assert np.linalg.norm(np.diff(path, axis=0), axis=1).sum() >= 1000.0
    assert off_axis_deg(path) >= 45.0
    assert radius.min() <= 0.62 * radius.max()                         # the stenosis
    with Twin(ph, render=False) as twin:
        assert twin.layout.tube_length_m >= 1.0
        assert link_count(twin.cfg.scope, twin.layout.tube_length_m) <= MAX_LINKS


@pytest.mark.slow
@pytest.mark.parametrize("name", ["spline-0", "spline-1", "arcs"])
def test_the_demonstrator_goes_to_the_end_of_a_1m_lumen_and_back(name, tmp_path):
    ph, _, _ = _family(name, tmp_path)
    with Twin(ph, render=False) as twin:
        r = run_demonstrator_episode(twin, seed=0, max_steps=3000)
    assert r.reached_target and r.returned_to_start, r.to_dict()
    assert r.wrong_direction_steps < 0.1 * (r.steps_forward + r.steps_back), r.to_dict()


def test_an_obj_of_quads_loads_whole_and_a_broken_one_is_one_line(tmp_path):
    """open3d's reader keeps only an OBJ's triangles; the loader reads its faces itself."""
    from twin.errors import MeshError
    from twin.phantoms.custom import _read_mesh

    mesh, centerline, _ = arc_tube(tmp_path)
    quads = sum(1 for line in mesh.read_text().splitlines() if line.startswith("f ") and len(line.split()) == 5)
    tris = sum(1 for line in mesh.read_text().splitlines() if line.startswith("f ") and len(line.split()) == 4)
    assert len(_read_mesh(mesh, "m").triangles) == 2 * quads + tris and quads > 1000
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 9\n")
    with pytest.raises(MeshError, match=r"^mesh file bad.obj: a face refers to vertex 9 of 3$"):
        load_custom(bad, centerline)
