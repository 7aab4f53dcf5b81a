"""A user's own lumen: a mesh (OBJ, STL or PLY, e.g. a CT segmentation of a real phantom)
and its centerline file, made into a phantom the twin loads like the procedural ones."""

from __future__ import annotations

import csv
import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d

from twin.centerline import Centerline
from twin.config import ScopeConfig
from twin.errors import CenterlineError, MeshError, TwinError
from twin.phantoms import shapes
from twin.phantoms.meshing import check_watertight, clean, corner_uvs, orient_inward, _samples
from twin.phantoms.model import Phantom
from twin.phantoms.registry import GEOMETRY_VERSION, _load_cached, _store, cache_root
from twin.vector import dot, norm

# the cache key of a user's lumen: its files, the units and the code that makes the phantom
VERSION = hashlib.sha1(GEOMETRY_VERSION.encode() + Path(__file__).read_bytes()).hexdigest()[:8]


@dataclass(frozen=True)
class LumenFiles:
    """A user's lumen as files: what `--mesh`, `--centerline` and `--units` name, and what
    a session recorded in it keeps (paths made absolute) to be replayed."""

    mesh: str
    centerline: str
    units: str = "mm"

    def resolved(self) -> "LumenFiles":
        return LumenFiles(str(Path(self.mesh).resolve()), str(Path(self.centerline).resolve()), self.units)

    def load(self, **kw) -> Phantom:
        return load_custom(self.mesh, self.centerline, self.units, **kw)


UNIT_M = {"mm": 1e-3, "m": 1.0}     # metres per unit of a user's files
MAX_TRIANGLES = 40_000      # denser user meshes are decimated: contact cost grows with the triangles
ENTRY_SLAB_M = 1.0e-3       # the collision mesh opens everything this close behind the entry's plane (a cap drawn
                            # at the centerline's first point)
END_GAP_M = 1.0e-3          # centerline points closer than this to a surface at a path's ends lie on a cap
CLEAR_MARGIN_M = 1.0e-3     # start pose: the straight tube stays this far inside the wall


def _read_mesh(path: Path, what: str) -> o3d.geometry.TriangleMesh:
    """open3d's reader, but OBJ faces read here: open3d keeps only the triangles of an OBJ
    and drops every face with more corners, which Blender and most CAD tools write (quads).
    Polygons are fanned into triangles; `v/vt/vn` corners and negative indices as OBJ has them."""
    if path.suffix.lower() != ".obj":
        return o3d.io.read_triangle_mesh(str(path))
    verts, tris = [], []
    try:
        for line in path.read_text(errors="replace").splitlines():
            parts = line.split()
            if parts and parts[0] == "v":
                verts.append([float(x) for x in parts[1:4]])
            elif parts and parts[0] == "f":
                idx = [int(c.split("/")[0]) for c in parts[1:]]
                idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
                tris += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]
    except ValueError as e:
        raise MeshError(f"{what}: not a readable OBJ ({e})") from None
    v, f = np.asarray(verts, float).reshape(-1, 3), np.asarray(tris, np.int32).reshape(-1, 3)
    bad = f[(f < 0) | (f >= len(v))]
    if len(bad):
        raise MeshError(f"{what}: a face refers to vertex {int(bad[0]) + 1} of {len(v)}")
    return o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))


def load_custom(mesh_path: str | Path, centerline_path: str | Path, units: str = "mm",
                name: str = "custom", scope: ScopeConfig = ScopeConfig()) -> Phantom:
    """A user's lumen (OBJ/STL/PLY, e.g. a CT segmentation of a real phantom) and its
    centerline file. The centerline is either CSV/TXT rows `x,y,z[,radius]` (one path,
    entry first, an optional header naming the columns) or JSON `{"branches": [{"points":
    [[x,y,z],...], "radius": r|[...], "parent": null|int}], "start_s": s, "targets":
    [[branch, s], ...]}`.

    The mesh may be open where the centerline starts (the entry) and at its distal ends
    (a CT volume cut there): each such hole is capped; a hole anywhere else is refused.
    Faces may point either way. Centerline points before the mesh (a path drawn from
    outside the opening) are dropped. Refused up front, with where and why: a lumen
    narrower than the scope (`scope`), a turn sharper than it can follow. The
    start pose is placed where the straight tube clears the wall."""
    scale = UNIT_M.get(units)
    if scale is None:
        raise TwinError(f"unknown units '{units}' (choose mm or m)")
    mesh_path, centerline_path = Path(mesh_path), Path(centerline_path)
    if not mesh_path.is_file():
        raise MeshError(f"mesh file not found: {mesh_path}")
    if mesh_path.suffix.lower() not in (".obj", ".stl", ".ply"):
        raise MeshError(f"mesh file {mesh_path.name}: unsupported format (use OBJ, STL or PLY)")
    if not centerline_path.is_file():
        raise CenterlineError(f"centerline file not found: {centerline_path}")
    digest = hashlib.sha1(mesh_path.read_bytes() + centerline_path.read_bytes()
                          + f"{units}{VERSION}{scope.outer_diameter_mm}".encode()).hexdigest()[:12]
    folder = cache_root() / f"{name}-{digest}"
    if (folder / "phantom.json").exists():
        return _load_cached(folder)

    what = f"mesh file {mesh_path.name}"
    mesh = _read_mesh(mesh_path, what)
    if len(mesh.triangles) == 0:
        raise MeshError(f"{what}: no triangles could be read")
    mesh.scale(scale, center=(0.0, 0.0, 0.0))
    mesh = clean(mesh)
    branches, start_s, targets = _read_centerline(centerline_path, scale)
    mesh = _cap_open_ends(mesh, branches, what, units)
    check_watertight(mesh, what)
    if len(mesh.triangles) > MAX_TRIANGLES:
        mesh = clean(mesh.simplify_quadric_decimation(MAX_TRIANGLES))
        check_watertight(mesh, f"{what} (decimated to {MAX_TRIANGLES} triangles)")

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    clearance = []
    for bi, (bname, cl, parent) in enumerate(branches):
        sd = scene.compute_signed_distance(o3d.core.Tensor(cl.points.astype(np.float32))).numpy().astype(np.float64)
        # a path drawn from outside the opening starts where it enters; its points on a cap
        # (within END_GAP_M of a surface at either end) are no lumen
        inside = np.nonzero(sd < -END_GAP_M)[0]
        first = int(inside[0]) if bi == 0 and len(inside) else 0
        last = int(inside[-1]) + 1 if len(inside) else len(sd)
        if (first, last) != (0, len(sd)):
            cl = Centerline(cl.points[first:last], cl.radius[first:last])
            sd = sd[first:last]
        outside = np.nonzero(sd > 0)[0]
        if len(outside):
            p = cl.points[outside[0]] / scale
            raise CenterlineError(f"centerline point {outside[0]} of branch '{bname}' at "
                                  f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) {units} lies outside the mesh")
        if len(cl.points) < 2:
            raise CenterlineError(f"centerline branch '{bname}' has fewer than two points inside the mesh")
        free = radial_clearance(scene, cl)
        if np.all(cl.radius <= 0):      # no radius given: the distance to the wall
            cl = Centerline(cl.points, free)
        branches[bi] = (bname, cl, parent)
        clearance.append(free)
    check_passable(branches, clearance, scope, units)
    if start_s is None:
        start_s = start_position(branches[0][1], clearance[0], scope)
    room = float(np.interp(start_s, branches[0][1].s, clearance[0])) - scope.radius_m - CLEAR_MARGIN_M
    spec = shapes.LumenSpec(branches, [shapes.no_folds] * len(branches), start_s, 0.8 * float(branches[0][1].radius[0]),
                            targets or [(i, -0.004) for i in range(len(branches))
                                        if all(b[2] != i for b in branches)],
                            max(0.005, float(np.median(branches[0][1].radius))), "custom")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    pts = np.concatenate([b[1].points for b in branches])
    f = orient_inward(v, f, pts)
    uv = corner_uvs(v, f, _samples(spec))
    files = LumenFiles(str(mesh_path), str(centerline_path), units).resolved()
    return _store(folder, name, 0, {"mesh": files.mesh, "centerline": files.centerline, "units": units},
                  spec, v, f, uv, entry_slab_m=ENTRY_SLAB_M, start_bend_max_deg=start_bend_within(room, scope))


def _cap_open_ends(mesh: o3d.geometry.TriangleMesh, branches, what: str, units: str) -> o3d.geometry.TriangleMesh:
    """Each open boundary loop near the centerline's start or a branch's distal end closed
    by a fan around its centroid; any other opening refused, naming where it is."""
    f = np.asarray(mesh.triangles)
    v = np.asarray(mesh.vertices)
    edges = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    _, inv, count = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    boundary = edges[count[inv.reshape(-1)] == 1]          # directed as their one face has them
    if len(boundary) == 0:
        return mesh
    ends = [branches[0][1].points[0]] + [b[1].points[-1] for i, b in enumerate(branches)
                                          if all(o[2] != i for o in branches)]
    slack = 5e-3 + float(branches[0][1].radius.max())      # the radius, where the file gives one
    nxt = {int(a): int(b) for a, b in boundary}
    caps, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, k = [], start
        while k not in seen and k in nxt:
            seen.add(k)
            loop.append(k)
            k = nxt[k]
        centre = v[loop].mean(0)
        span = float(np.linalg.norm(v[loop] - centre, axis=1).max())
        gap = min(float(norm(centre - e)) for e in ends)
        if gap > span + slack:
            c = centre / UNIT_M[units]
            raise MeshError(f"{what}: not watertight: an opening of {len(loop)} edges around ({c[0]:.1f}, {c[1]:.1f}, "
                            f"{c[2]:.1f}) {units}, away from the lumen's entry and ends (only those may be open)")
        caps.append((loop, centre))
    v_new, f_new = [v], [f]
    n = len(v)
    for loop, centre in caps:
        v_new.append(centre[None])
        # the boundary edge a->b belongs to a face a, b, x; the cap face b, a, centre keeps the winding
        f_new.append(np.array([(nxt[a], a, n) for a in loop]))
        n += 1
    out = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.concatenate(v_new)),
                                    o3d.utility.Vector3iVector(np.concatenate(f_new)))
    return clean(out)


def check_passable(branches, clearance: list[np.ndarray], scope: ScopeConfig, units: str) -> None:
    """Refuse, up front, a lumen the scope cannot pass: narrower than the tube anywhere
    on a path, or turning more sharply than the scope can follow (the
    turn radius of the centerline, plus what the lumen's width leaves to cut the corner,
    under the bending section's tightest curve: its length over its largest bend)."""
    k = 1.0 / UNIT_M[units]
    r_scope = scope.radius_m
    min_turn_m = scope.bending_links * scope.bending_link_length_mm * 1e-3 / np.radians(scope.bend_limit_deg)
    leaves = [i for i in range(len(branches)) if all(b[2] != i for b in branches)]
    for i, ((bname, cl, parent), free) in enumerate(zip(branches, clearance)):
        # near a capped end the rays meet the cap, not a narrowing
        edge = float(np.median(free)) + 2e-3
        free = np.where(((cl.s < edge) & (parent is None)) | ((cl.s > cl.length - edge) & (i in leaves)), np.inf, free)
        narrow = int(np.argmin(free))
        if free[narrow] < r_scope:
            p = cl.points[narrow] * k
            raise MeshError(f"the lumen is too narrow for the scope: {2 * free[narrow] * 1e3:.1f} mm across at "
                            f"{cl.s[narrow] * 1e3:.0f} mm along branch '{bname}' ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) "
                            f"{units}; the scope is {2 * r_scope * 1e3:.1f} mm across")
        turn = turn_radius(cl)
        reach = turn + 2.0 * np.maximum(free - r_scope, 0.0)      # cutting the corner within the lumen
        sharp = int(np.argmin(reach))
        if reach[sharp] < min_turn_m:
            p = cl.points[sharp] * k
            raise MeshError(f"the lumen turns too sharply for the scope: a {turn[sharp] * 1e3:.0f} mm turn radius at "
                            f"{cl.s[sharp] * 1e3:.0f} mm along branch '{bname}' ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) "
                            f"{units}, {2 * free[sharp] * 1e3:.1f} mm across; it follows no turn tighter than "
                            f"{min_turn_m * 1e3:.0f} mm")


def radial_clearance(scene: o3d.t.geometry.RaycastingScene, cl: Centerline, rays: int = 16) -> np.ndarray:
    """Per centerline point, the distance to the wall across the path: the nearest hit of
    `rays` rays square to the centerline (a cap at an end, ahead or behind, is no narrowing)."""
    _, n, b = cl.frames()
    ang = np.linspace(0, 2 * np.pi, rays, endpoint=False)
    dirs = np.cos(ang)[None, :, None] * n[:, None] + np.sin(ang)[None, :, None] * b[:, None]
    origins = np.broadcast_to(cl.points[:, None], dirs.shape)
    q = np.concatenate([origins, dirs], axis=-1).reshape(-1, 6).astype(np.float32)
    hit = scene.cast_rays(o3d.core.Tensor(q))["t_hit"].numpy().reshape(len(cl.points), rays)
    return hit.min(axis=1).astype(np.float64)


def turn_radius(cl: Centerline, window_m: float = 10e-3) -> np.ndarray:
    """Per centerline point, the radius of the turn the path makes over `window_m`
    (chord over the angle between the tangents there; inf where straight)."""
    s = cl.s
    out = np.full(len(s), np.inf)
    for i, si in enumerate(s):
        a, b = max(0.0, si - window_m / 2), min(cl.length, si + window_m / 2)
        if b - a < window_m / 4:
            continue
        ta, tb = cl.tangent_at(a, span=2e-3), cl.tangent_at(b, span=2e-3)
        angle = float(np.arccos(np.clip(dot(ta, tb), -1.0, 1.0)))
        if angle > 1e-6:
            out[i] = (b - a) / angle
    return out


def start_bend_within(room_m: float, scope: ScopeConfig) -> float:
    """The largest total bend (deg) that moves the tip less than `room_m` off the tube's
    axis: a constant-curvature bending section of length L bent by theta sets the tip
    L (1 - cos theta) / theta + tip sin theta aside."""
    bend_len, tip = scope.bending_links * scope.bending_link_length_mm * 1e-3, scope.tip_length_mm * 1e-3
    theta = np.radians(np.arange(0.0, 20.01, 0.05))[1:]
    aside = bend_len * (1 - np.cos(theta)) / theta + tip * np.sin(theta)
    ok = theta[aside <= room_m]
    return float(np.degrees(ok[-1])) if len(ok) else 0.0


def start_position(cl: Centerline, clearance: np.ndarray, scope: ScopeConfig, most_m: float = 0.02) -> float:
    """Arc length of the tip at zero insertion: as far in as the straight tube, entering
    along the centerline's first tangent, keeps `CLEAR_MARGIN_M` inside the wall, at most
    `most_m` and a tenth of the path, at least the tip's own length."""
    axis = cl.tangent_at(0.0, span=0.01)
    rel = cl.points - cl.points[0]
    along = dot(rel, axis)
    off = np.linalg.norm(rel - along[:, None] * axis, axis=1)       # centerline from the straight line
    room = clearance - scope.radius_m - CLEAR_MARGIN_M
    least = (scope.tip_length_mm + 2.0) * 1e-3
    s = min(most_m, 0.1 * cl.length)
    bad = np.nonzero((off > room) & (cl.s <= s))[0]
    if len(bad):
        s = float(cl.s[bad[0]])
    return max(s, min(least, 0.5 * cl.length))


def _table_rows(path: Path) -> np.ndarray:
    """x,y,z[,radius] rows of a CSV (or whitespace-separated) centerline. A first row that
    is not numbers is a header, and its names pick the columns (x, y, z, and radius or r),
    in any order; other columns are left out."""
    with open(path, newline="", encoding="utf-8-sig") as fh:       # CRLF, a BOM from spreadsheets
        lines = [ln for ln in fh.read().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if path.suffix.lower() == ".csv":
        cells = [[c.strip().strip('"') for c in row] for row in csv.reader(lines)]
    else:
        cells = [ln.split() for ln in lines]
    if not cells:
        raise ValueError("no rows")
    columns = None
    try:
        [float(c) for c in cells[0]]
    except ValueError:                             # a header
        names = [c.lower() for c in cells[0]]
        want = ["x", "y", "z"] + [n for n in ("radius", "r") if n in names][:1]
        missing = [n for n in ("x", "y", "z") if n not in names]
        if missing:
            raise ValueError(f"the header {','.join(cells[0])} has no column {', '.join(missing)}") from None
        columns = [names.index(n) for n in want]
        cells = cells[1:]
    rows = [[float(row[i]) for i in columns] if columns else [float(c) for c in row] for row in cells]
    if len({len(r) for r in rows}) > 1:
        raise ValueError("rows of different lengths")
    return np.asarray(rows, dtype=np.float64).reshape(len(rows), -1)


def _read_centerline(path: Path, scale: float):
    try:
        if path.suffix.lower() == ".json":
            d = json.loads(path.read_text())
            branches = []
            for i, b in enumerate(d["branches"]):
                pts = np.asarray(b["points"], dtype=np.float64) * scale
                if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
                    raise CenterlineError(f"centerline file {path.name}: branch {i} needs at least two [x, y, z] points")
                parent = b.get("parent")
                if parent is not None and not (isinstance(parent, int) and 0 <= parent < i):
                    raise CenterlineError(f"centerline file {path.name}: branch {i} has parent {parent!r}; "
                                          f"a parent must be an earlier branch's index")
                r = np.broadcast_to(np.asarray(b.get("radius", 0.0), dtype=np.float64) * scale, (len(pts),))
                branches.append((b.get("name", f"branch{i}"), Centerline(pts, r), parent))
            targets = [(int(b), float(s_) * scale) for b, s_ in d.get("targets", [])]
            if any(not 0 <= b < len(branches) for b, _ in targets):
                raise CenterlineError(f"centerline file {path.name}: a target names a branch that does not exist")
            start = float(d["start_s"]) * scale if "start_s" in d else None
            return branches, start, targets
        rows = _table_rows(path)
    except (ValueError, KeyError, TypeError, IndexError, json.JSONDecodeError) as e:
        raise CenterlineError(f"centerline file {path.name}: cannot parse ({e})") from None
    if rows.shape[1] not in (3, 4) or len(rows) < 2:
        raise CenterlineError(f"centerline file {path.name}: expected rows of x,y,z[,radius] (at least two)")
    pts = rows[:, :3] * scale
    r = rows[:, 3] * scale if rows.shape[1] == 4 else np.zeros(len(rows))
    cl = Centerline(pts, r)
    return [("path", cl.resampled(0.5e-3), None)], None, []
