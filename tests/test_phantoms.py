"""Procedural phantoms: reproducible from (seed, params), watertight, with centerlines,
start and target regions; a user's mesh + centerline loads the same way; bad files
are refused with a one-line error."""

import json

import numpy as np
import open3d as o3d
import pytest

from twin.errors import CenterlineError, MeshError, TwinError, UnknownPhantomError
from twin.phantoms import build_phantom, load_custom
from twin.sim import Twin


@pytest.mark.parametrize("name", ["colon", "colon-wide", "lung", "stomach"])
def test_phantom_is_watertight_with_regions_inside_the_lumen(name):
    ph = build_phantom(name)
    # OBJ readers split vertices along texture seams; weld them before checking
    mesh = o3d.io.read_triangle_mesh(str(ph.mesh_path)).remove_duplicated_vertices()
    assert mesh.is_edge_manifold(allow_boundary_edges=False) and mesh.is_vertex_manifold()
    assert 5_000 < len(mesh.triangles) <= 30_000
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    pts = np.vstack([ph.start.center] + [t.center for t in ph.targets]).astype(np.float32)
    assert np.all(scene.compute_signed_distance(o3d.core.Tensor(pts)).numpy() < 0)
    for k in range(len(ph.targets)):
        path = ph.path_to(k)
        assert path.length > 0.15
        assert ph.targets[k].contains(path.point_at(path.project(ph.targets[k].center)[0]))


def test_lung_has_three_generations_and_tapering_branches():
    ph = build_phantom("lung")
    assert len(ph.targets) >= 8                   # 2^3 distal endpoints
    depth = {0: 0}
    for i, b in enumerate(ph.branches[1:], 1):
        depth[i] = depth[b.parent] + 1
        assert b.centerline.radius.mean() < ph.branches[b.parent].centerline.radius.mean()
    assert max(depth.values()) >= 3


@pytest.mark.slow
def test_same_seed_same_phantom_other_seed_other_phantom(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path))
    a = build_phantom("colon", seed=5)
    b = build_phantom("colon", seed=5)       # from the cache
    c = build_phantom("colon", seed=6)
    assert a.mesh_path == b.mesh_path
    assert np.array_equal(a.branches[0].centerline.points, b.branches[0].centerline.points)
    assert not np.allclose(a.branches[0].centerline.points, c.branches[0].centerline.points)
    # the cached entry is byte-identical to a fresh build
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "fresh"))
    d = build_phantom("colon", seed=5)
    assert d.mesh_path.read_bytes() == a.mesh_path.read_bytes()


def _carina_grid() -> np.ndarray:
    """Voxel points around the lung's trachea end and carina [N, 3] m."""
    x = np.arange(0.09, 0.115, 0.7e-3)
    yz = np.arange(-0.014, 0.014, 0.7e-3)
    return np.stack(np.meshgrid(x, yz, yz, indexing="ij"), -1).reshape(-1, 3)


def test_the_wall_field_does_not_depend_on_which_tied_sample_a_kd_tree_returns(monkeypatch):
    # The lung's trachea lies straight on the voxel grid, so many grid points are (within
    # rounding) as far from two centerline samples; which one a k-d tree returns among
    # the k nearest depends on its arithmetic, i.e. on the CPU. A tree that breaks such
    # ties at random must give the same field, so the mesh (and the mesh digest a
    # session records for exact replay) is the same on every machine.
    from scipy.spatial import cKDTree

    from twin.phantoms import meshing, shapes

    class TieShufflingTree(cKDTree):
        def query(self, x, k=1, **kw):
            d, i = super().query(x, k=k + 2, **kw)
            key = np.round(d, 15) + np.random.default_rng(7).random(d.shape) * 1e-17   # ties in random order
            order = np.argsort(key, axis=1)[:, :k]
            return np.take_along_axis(d, order, 1), np.take_along_axis(i, order, 1)

    spec = shapes.GENERATORS["lung"](np.random.default_rng(0))
    samples = meshing._samples(spec)
    grid = _carina_grid()
    phi = meshing._field(spec, grid, samples)
    monkeypatch.setattr(meshing, "cKDTree", TieShufflingTree)
    assert (phi < 0).mean() > 0.05                                            # the lumen is in the box
    assert np.array_equal(meshing._field(spec, grid, samples), phi)


def test_the_lung_does_not_depend_on_the_blas_kernels_of_the_cpu(monkeypatch):
    # numpy's dot and vector norm go through BLAS, whose kernels OpenBLAS picks by CPU:
    # its AVX-512 ones rounded a centerline frame one unit in the last place away from
    # the AVX2 ones, and the lung's mesh (and every digest recorded in it) changed. A BLAS
    # that rounds the other way must leave the wall field as it is.
    from twin.phantoms import meshing, shapes

    spec = shapes.GENERATORS["lung"](np.random.default_rng(0))
    grid = _carina_grid()
    phi = meshing._field(spec, grid, meshing._samples(spec))
    dot, norm = np.dot, np.linalg.norm

    def vector_norm(x, *args, **kw):        # the BLAS form: a vector's length (axis= forms are numpy's own loops)
        return np.nextafter(norm(x, *args, **kw), np.inf) if np.ndim(x) == 1 and not args and not kw else \
            norm(x, *args, **kw)

    monkeypatch.setattr(np, "dot", lambda a, b: np.nextafter(dot(a, b), np.inf))
    monkeypatch.setattr(np.linalg, "norm", vector_norm)
    spec = shapes.GENERATORS["lung"](np.random.default_rng(0))
    assert np.array_equal(meshing._field(spec, grid, meshing._samples(spec)), phi)


def test_the_texture_does_not_depend_on_the_cpu_kernels_opencv_picks():
    # OpenCV dispatches SIMD kernels by CPU; with them off (as on a CPU without them)
    # the mucosa must come out texel for texel the same, or frames replay inexactly.
    import cv2

    from twin.phantoms.texture import mucosa_texture

    fast = mucosa_texture("colon", 3, size=256)
    cv2.setUseOptimized(False)
    try:
        plain = mucosa_texture("colon", 3, size=256)
    finally:
        cv2.setUseOptimized(True)
    assert fast.shape == (256, 256, 3) and fast.std() > 5.0
    assert np.array_equal(fast, plain)


def test_phantom_params_change_geometry_and_unknown_params_are_refused():
    wide = build_phantom("colon", params={"radius_mm": 16.0})
    assert wide.branches[0].centerline.radius.max() > build_phantom("colon").branches[0].centerline.radius.max()
    with pytest.raises(TwinError, match="unknown parameter"):
        build_phantom("colon", params={"radius": 3})


def test_the_wide_colon_is_the_colon_with_one_dilated_stretch():
    from twin.phantoms import shapes

    colon = shapes.colon(np.random.default_rng(0)).branches[0][1]
    assert colon.radius.max() < 16.5e-3             # the colon alone never widens past its +-12 %
    for seed in range(4):
        cl = shapes.wide_colon(np.random.default_rng(seed)).branches[0][1]
        assert cl.length == pytest.approx(colon.length, abs=1e-3)
        assert 1.7 * 0.88 * 14e-3 <= cl.radius.max() <= 2.4 * 1.12 * 14e-3
        wide = cl.s[cl.radius > 20e-3]               # one stretch, inside the sigmoid and descending colon
        assert 0.02 < wide.max() - wide.min() < 0.14 and 0.08 < wide.min() and wide.max() < 0.39
        assert np.all(np.diff(wide) < 1e-3)
        assert np.all(cl.radius[cl.s < 0.06] < 16.5e-3)   # the rectum and its entry as in the colon


def test_unknown_phantom_name():
    with pytest.raises(UnknownPhantomError, match="unknown phantom 'pancreas'"):
        build_phantom("pancreas")


def _export_user_files(tmp_path, fmt="stl"):
    """A CT-like export of the colon: the mesh in mm plus a CSV centerline."""
    ph = build_phantom("colon")
    mesh = o3d.io.read_triangle_mesh(str(ph.mesh_path))
    mesh.scale(1000.0, center=(0, 0, 0))
    mesh.compute_triangle_normals()
    mesh_file = tmp_path / f"scan.{fmt}"
    o3d.io.write_triangle_mesh(str(mesh_file), mesh)
    cl = ph.branches[0].centerline
    csv = tmp_path / "centerline.csv"
    np.savetxt(csv, np.column_stack([cl.points * 1000.0, cl.radius * 1000.0])[::4], delimiter=",")
    return mesh_file, csv, ph


def test_user_mesh_and_centerline_load_and_drive(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))
    mesh_file, csv, ref = _export_user_files(tmp_path)
    ph = load_custom(mesh_file, csv, units="mm")
    assert ph.name == "custom" and len(ph.targets) == 1
    assert ph.branches[0].centerline.length == pytest.approx(ref.branches[0].centerline.length, rel=0.02)
    with Twin(ph, render=True) as tw:
        obs = tw.reset(seed=0)
        for _ in range(10):
            obs = tw.step([-50.0, 0.0, 0.0])
        assert obs.depth_mm > 20 and obs.rgb.mean() > 10
    # the same centerline as a spreadsheet writes it: a header naming the columns in its own
    # order, an extra column, CRLF line ends
    rows = np.loadtxt(csv, delimiter=",")
    (tmp_path / "header.csv").write_bytes(("radius,Z,note,x,y\r\n" + "".join(
        f"{r[3]},{r[2]},a,{r[0]},{r[1]}\r\n" for r in rows)).encode())
    again = load_custom(mesh_file, tmp_path / "header.csv", units="mm")
    assert np.array_equal(again.branches[0].centerline.points, ph.branches[0].centerline.points)
    (tmp_path / "bad.csv").write_text("x,y,depth\n0,0,1\n0,0,2\n")
    with pytest.raises(CenterlineError, match=r"^centerline file bad.csv: cannot parse \(the header x,y,depth has no column z\)$"):
        load_custom(mesh_file, tmp_path / "bad.csv", units="mm")


def test_json_centerline_with_branches(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))
    mesh_file, _, ref = _export_user_files(tmp_path, "ply")
    cl = ref.branches[0].centerline
    spec = {"branches": [{"name": "colon", "points": (cl.points[::10] * 1000).tolist(), "parent": None}],
            "start_s": 30.0, "targets": [[0, 380.0]]}
    (tmp_path / "cl.json").write_text(json.dumps(spec))
    ph = load_custom(mesh_file, tmp_path / "cl.json")
    assert ph.targets[0].center == pytest.approx(cl.point_at(0.38), abs=2e-3)
    assert 0.005 < ph.branches[0].centerline.radius.mean() < 0.02     # measured from the wall


def test_missing_mesh_file(tmp_path):
    with pytest.raises(MeshError, match="mesh file not found"):
        load_custom(tmp_path / "nope.stl", tmp_path / "cl.csv")


def test_a_tube_open_at_both_ends_is_capped_there(tmp_path, monkeypatch):
    # an open cylinder (a CT volume cut at both ends): each end is closed, the entry opened
    # again for the tube (an opening anywhere else: tests/test_custom_lumens.py)
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=10.0, height=100.0, resolution=24, split=4)
    tris = np.asarray(mesh.triangles)
    verts = np.asarray(mesh.vertices)
    keep = [i for i, t in enumerate(tris) if not np.all(np.abs(np.abs(verts[t, 2]) - 50.0) < 1e-6)
            and not (np.any(np.linalg.norm(verts[t, :2], axis=1) < 1e-6))]
    mesh.triangles = o3d.utility.Vector3iVector(tris[keep])
    f = tmp_path / "open.obj"
    o3d.io.write_triangle_mesh(str(f), mesh)
    (tmp_path / "cl.csv").write_text("0,0,-50\n0,0,50\n")
    ph = load_custom(f, tmp_path / "cl.csv")
    closed = o3d.io.read_triangle_mesh(str(ph.mesh_path)).remove_duplicated_vertices()
    assert closed.is_edge_manifold(allow_boundary_edges=False)
    assert ph.entry_point[2] == pytest.approx(-0.049, abs=1e-3)     # the path starts inside, past the cap
    with Twin(ph, render=False) as tw:
        assert tw.reset(seed=0).contact_force_n == 0.0


def test_centerline_outside_the_mesh_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))
    mesh_file, csv, _ = _export_user_files(tmp_path)
    rows = np.loadtxt(csv, delimiter=",")
    rows[len(rows) // 2, :3] += [0.0, 0.0, 80.0]          # one point 8 cm off the lumen
    np.savetxt(csv, rows, delimiter=",")
    with pytest.raises(CenterlineError, match=r"centerline point \d+ .* lies outside the mesh"):
        load_custom(mesh_file, csv)


def test_json_centerline_with_a_bad_parent_is_one_clear_error(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))
    mesh_file, _, ref = _export_user_files(tmp_path, "ply")
    pts = (ref.branches[0].centerline.points[::10] * 1000).tolist()
    (tmp_path / "cl.json").write_text(json.dumps({"branches": [{"points": pts, "parent": 3}]}))
    with pytest.raises(CenterlineError, match="parent"):
        load_custom(mesh_file, tmp_path / "cl.json")
