"""From a `LumenSpec` to a watertight, textured lumen mesh.

The wall is the zero set of an implicit field around the centerlines (distance to the
nearest centerline sample minus the folded radius there), meshed with marching cubes
(scikit-image), then cleaned, checked and decimated with open3d. Faces point into the
lumen, since the camera looks at the wall from inside. Texture coordinates wrap
around each branch (u = angle) and run along the path (v = arc length)."""

from __future__ import annotations

from pathlib import Path
from typing import Callable

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from twin.errors import MeshError
from twin.phantoms.shapes import LumenSpec
from twin.vector import dot


def _samples(spec: LumenSpec):
    """Per centerline sample: position, branch, arc length on branch and from the entry,
    radius, and a parallel-transport frame (normal, binormal)."""
    pts, br, s_loc, s_glob, rad, nrm, bin_ = [], [], [], [], [], [], []
    offsets: list[float] = []
    for i, (_, cl, parent) in enumerate(spec.branches):
        off = 0.0
        if parent is not None:
            pcl = spec.branches[parent][1]
            off = offsets[parent] + pcl.project(cl.points[0])[0]
        offsets.append(off)
        _, n, b = cl.frames()
        pts.append(cl.points); br.append(np.full(len(cl.points), i)); s_loc.append(cl.s)
        s_glob.append(cl.s + off); rad.append(cl.radius); nrm.append(n); bin_.append(b)
    cat = np.concatenate
    return cat(pts), cat(br), cat(s_loc), cat(s_glob), cat(rad), cat(nrm), cat(bin_)


def _angle_around(rel: np.ndarray, nrm: np.ndarray, bin_: np.ndarray) -> np.ndarray:
    """Angle of each offset `rel` around its centerline sample's frame, [K] rad."""
    return np.arctan2(np.einsum("ij,ij->i", rel, bin_), np.einsum("ij,ij->i", rel, nrm))


def _field(spec: LumenSpec, grid_pts: np.ndarray, samples, k: int = 6, chunk: int = 1 << 20) -> np.ndarray:
    """Signed distance to the wall at each grid point, from its `k` nearest centerline
    samples, all of those tied with the k-th included.

    Why the ties: a straight centerline on the voxel grid (the lung's trachea) puts many
    grid points at exactly equal distance from two samples, and which of them a k-d tree
    returns as the k-th depends on the machine (rounding in its distance arithmetic):
    the same seed gave another lung mesh on another CPU, and its sessions could not be
    replayed there. The distances are recomputed here in plain IEEE arithmetic, so the
    set, and the field, are the same everywhere."""
    pts, rad = samples[0], samples[4]
    tree = cKDTree(pts)
    reach = float(rad.max()) * 1.25 + 0.004
    phi = np.full(len(grid_pts), reach, dtype=np.float64)
    for lo in range(0, len(grid_pts), chunk):
        g = grid_pts[lo:lo + chunk]
        _, idx = tree.query(g, k=k + 4, distance_upper_bound=reach, workers=-1)
        found = idx < len(pts)
        rel = g[:, None, :] - pts[np.where(found, idx, 0)]
        d = np.sqrt(rel[..., 0] * rel[..., 0] + rel[..., 1] * rel[..., 1] + rel[..., 2] * rel[..., 2])
        d[~found] = np.inf
        kth = np.sort(d, axis=1)[:, k - 1:k]
        phi[lo:lo + chunk] = _wall_distance(spec, samples, rel, d, idx, found & (d <= kth), reach)
    return phi


def _wall_distance(spec: LumenSpec, samples, rel, d, idx, use, reach: float) -> np.ndarray:
    """min over the used samples of (distance - wall radius there), `reach` where none."""
    _, br, s_loc, _, rad, nrm, bin_ = samples
    phi = np.full(len(d), reach, dtype=np.float64)
    for j in range(d.shape[1]):
        ok = use[:, j]
        if not ok.any():
            continue
        ii = idx[ok, j]
        theta = _angle_around(rel[ok, j], nrm[ii], bin_[ii])
        wall = np.empty(len(ii))
        for b in np.unique(br[ii]):
            m = br[ii] == b
            wall[m] = spec.folds[b](s_loc[ii][m], theta[m], rad[ii][m])
        phi[ok] = np.minimum(phi[ok], d[ok, j] - wall)
    return phi


STAGES = ("implicit field", "marching cubes", "clean + smooth", "decimate", "texture coordinates")


def build_mesh(spec: LumenSpec, voxel_m: float, target_triangles: int,
               on_stage: Callable[[str], None] = lambda stage: None):
    """Returns (vertices [V,3] m, triangles [T,3], corner uvs [T,3,2]). `on_stage` is
    called as each of `STAGES` begins (for a progress bar)."""
    on_stage(STAGES[0])
    samples = _samples(spec)
    pts, rad = samples[0], samples[4]
    pad = float(rad.max()) * 1.3 + 3 * voxel_m
    lo, hi = pts.min(0) - pad, pts.max(0) + pad
    shape = np.ceil((hi - lo) / voxel_m).astype(int) + 1
    axes = [lo[a] + voxel_m * np.arange(shape[a]) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    phi = _field(spec, grid, samples).reshape(shape)
    on_stage(STAGES[1])
    verts, faces, _, _ = marching_cubes(phi, level=0.0, spacing=(voxel_m,) * 3)
    verts = verts + lo

    on_stage(STAGES[2])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(faces))
    mesh = clean(mesh)
    # Taubin smoothing removes the voxel staircase without shrinking the lumen
    mesh = mesh.filter_smooth_taubin(number_of_iterations=10)
    on_stage(STAGES[3])
    if len(mesh.triangles) > target_triangles:
        mesh = clean(mesh.simplify_quadric_decimation(target_triangles))
    check_watertight(mesh, "generated lumen")
    on_stage(STAGES[4])
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.triangles)
    f = orient_inward(v, f, pts)
    return v, f, corner_uvs(v, f, samples)


def clean(mesh: o3d.geometry.TriangleMesh) -> o3d.geometry.TriangleMesh:
    mesh = mesh.remove_duplicated_vertices().remove_duplicated_triangles()
    mesh = mesh.remove_degenerate_triangles().remove_non_manifold_edges()
    # keep the largest connected piece: stray islands are not lumen
    tri_clusters, counts, _ = mesh.cluster_connected_triangles()
    tri_clusters = np.asarray(tri_clusters)
    if len(counts) > 1:
        mesh.remove_triangles_by_mask(tri_clusters != int(np.argmax(counts)))
    mesh = mesh.remove_unreferenced_vertices()
    mesh.compute_vertex_normals()
    return mesh


def check_watertight(mesh: o3d.geometry.TriangleMesh, what: str) -> None:
    if len(mesh.triangles) == 0:
        raise MeshError(f"{what}: mesh has no triangles")
    if not (mesh.is_edge_manifold(allow_boundary_edges=False) and mesh.is_vertex_manifold()):
        raise MeshError(f"{what}: mesh is not watertight (open boundary or non-manifold edges)")


def orient_inward(v: np.ndarray, f: np.ndarray, centerline_pts: np.ndarray) -> np.ndarray:
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    c = v[f].mean(1)
    _, i = cKDTree(centerline_pts).query(c)
    inward = np.einsum("ij,ij->i", n, centerline_pts[i] - c) > 0
    return f if inward.mean() > 0.5 else f[:, ::-1].copy()


def corner_uvs(v: np.ndarray, f: np.ndarray, samples) -> np.ndarray:
    pts, _, _, s_glob, rad, nrm, bin_ = samples
    _, i = cKDTree(pts).query(v)
    rel = v - pts[i]
    u = (_angle_around(rel, nrm[i], bin_[i]) / (2 * np.pi)) % 1.0
    circumference = 2 * np.pi * float(np.median(rad))
    vv = s_glob[i] / circumference
    uv = np.stack([u[f], vv[f]], -1)          # [T, 3, 2]
    # a face across the u seam would smear the whole texture: unwrap it (texture repeats)
    fu = uv[..., 0]
    wrap = (fu.max(1) - fu.min(1)) > 0.5
    fu[wrap] = np.where(fu[wrap] < 0.5, fu[wrap] + 1.0, fu[wrap])
    return uv


def open_entry(v: np.ndarray, f: np.ndarray, entry: np.ndarray, axis: np.ndarray, slab_m: float = 0.0) -> np.ndarray:
    """The faces of the collision mesh: the watertight lumen without the cap behind the
    entry plane (or less than `slab_m` in front of it: a cap at the entry point itself),
    so the tube enters through an opening (anus, mouth) and the part still outside never
    meets a wall."""
    behind = dot(v[f] - entry, axis).max(axis=1) < slab_m
    return f[~behind]


def write_obj(path: Path, v: np.ndarray, f: np.ndarray, uv: np.ndarray | None) -> None:
    """OBJ with per-corner texture coordinates. Every vertex normal is +z on purpose:
    the renderer's directional light is then pointed along +z so it shades nothing,
    and the tip light is computed from depth (see twin.camera)."""
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    lines.append("vn 0 0 1")
    if uv is None:
        lines += [f"f {a}//1 {b}//1 {c}//1" for a, b, c in f + 1]
    else:
        lines += [f"vt {a:.5f} {b:.5f}" for a, b in uv.reshape(-1, 2)]
        k = np.arange(1, len(f) * 3 + 1).reshape(-1, 3)
        lines += [f"f {a}/{ta}/1 {b}/{tb}/1 {c}/{tc}/1" for (a, b, c), (ta, tb, tc) in zip(f + 1, k)]
    path.write_text("\n".join(lines) + "\n")
