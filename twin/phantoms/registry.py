"""Building, caching and loading phantoms: the three procedural ones by name, and a
user's own mesh plus centerline file."""

from __future__ import annotations

import csv
import hashlib
import inspect
import json
import os
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
from tqdm import tqdm

from twin import centerline as centerline_mod
from twin.centerline import Centerline
from twin.errors import CenterlineError, MeshError, TwinError, UnknownPhantomError
from twin.phantoms import meshing, shapes, texture
from twin.phantoms.meshing import (STAGES, build_mesh, check_watertight, clean, corner_uvs, open_entry, orient_inward,
                                   write_obj, _samples)
from twin.phantoms.model import Branch, Phantom, Region
from twin.phantoms.texture import mucosa_texture

# The cache key includes the source of the modules that decide the geometry, so an
# edited generator never serves a stale mesh.
_GEOMETRY_SOURCES = (centerline_mod, shapes, meshing, texture, sys.modules[__name__])
GEOMETRY_VERSION = hashlib.sha1(b"".join(Path(m.__file__).read_bytes() for m in _GEOMETRY_SOURCES)).hexdigest()[:8]
NAMES = tuple(shapes.GENERATORS)
# marching-cubes voxel (m) and decimation target per phantom
MESH_SETTINGS = {"colon": (1.0e-3, 26000), "colon-wide": (1.0e-3, 30000), "lung": (0.7e-3, 30000), "stomach": (1.5e-3, 24000)}


def cache_root() -> Path:
    return Path(os.environ.get("ENDOLIFT_TWIN_CACHE", Path.home() / ".cache" / "endolift-twin")) / "phantoms"


def build_phantom(name: str, seed: int = 0, params: dict | None = None) -> Phantom:
    """The procedural phantom `name` for (seed, params), from the cache when built before."""
    if name not in shapes.GENERATORS:
        raise UnknownPhantomError(f"unknown phantom '{name}' (choose one of: {', '.join(NAMES)})")
    gen = shapes.GENERATORS[name]
    params = dict(params or {})
    allowed = [p for p in inspect.signature(gen).parameters if p != "rng"]
    bad = sorted(set(params) - set(allowed))
    if bad:
        raise TwinError(f"unknown parameter(s) {bad} for phantom '{name}' (allowed: {allowed})")
    key = hashlib.sha1(json.dumps([name, seed, params, GEOMETRY_VERSION], sort_keys=True).encode()).hexdigest()[:12]
    folder = cache_root() / f"{name}-{key}"
    if (folder / "phantom.json").exists():
        return _load_cached(folder)
    spec = gen(np.random.default_rng(seed), **params)
    voxel, tris = MESH_SETTINGS[name]
    with tqdm(total=len(STAGES), desc=f"building phantom {name} (seed {seed}, cached after)", unit="stage",
              leave=False) as bar:
        def stage(label: str) -> None:
            bar.set_postfix_str(label)
            bar.update(1)
        v, f, uv = build_mesh(spec, voxel, tris, on_stage=stage)
    return _store(folder, name, seed, params, spec, v, f, uv)


def _store(folder: Path, name, seed, params, spec: shapes.LumenSpec, v, f, uv) -> Phantom:
    tmp = folder.with_name(folder.name + f".tmp{os.getpid()}")
    tmp.mkdir(parents=True, exist_ok=True)
    write_obj(tmp / "lumen.obj", v, f, uv)
    cv2.imwrite(str(tmp / "mucosa.png"), mucosa_texture(spec.texture_style, seed)[..., ::-1])
    branches = tuple(Branch(n, cl, p) for n, cl, p in spec.branches)
    root = branches[0].centerline
    start = Region("start", root.point_at(spec.start_s_m), spec.start_radius_m)
    targets, target_branches = [], []
    for k, (b, s) in enumerate(spec.targets):
        cl = branches[b].centerline
        s = cl.length + s if s < 0 else s
        targets.append(Region(f"target_{k}_{branches[b].name}", cl.point_at(s), spec.target_radius_m))
        target_branches.append(b)
    ph = Phantom(name, tmp / "lumen.obj", tmp / "mucosa.png", branches, start, tuple(targets),
                 tuple(target_branches), seed, params)
    write_obj(ph.collision_path, v, open_entry(v, f, ph.entry_point, ph.entry_direction), None)
    ph.save(tmp)
    try:
        tmp.rename(folder)          # atomic: a half-built cache entry is never read
    except OSError:                 # another process built it meanwhile
        shutil.rmtree(tmp, ignore_errors=True)
    return _load_cached(folder)


def _load_cached(folder: Path) -> Phantom:
    return Phantom.from_json(json.loads((folder / "phantom.json").read_text()), folder)


# -- user meshes ---------------------------------------------------------------------------
def load_custom(mesh_path: str | Path, centerline_path: str | Path, units: str = "mm",
                name: str = "custom") -> Phantom:
    """A user's lumen (OBJ/STL/PLY, e.g. a CT segmentation of a real phantom) and its
    centerline file. The centerline is either CSV/TXT rows `x,y,z[,radius]` (one path,
    entry first) or JSON `{"branches": [{"points": [[x,y,z],...], "radius": r|[...],
    "parent": null|int}], "start_s": s, "targets": [[branch, s], ...]}`."""
    scale = {"mm": 1e-3, "m": 1.0}.get(units)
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
                          + f"{units}{GEOMETRY_VERSION}".encode()).hexdigest()[:12]
    folder = cache_root() / f"{name}-{digest}"
    if (folder / "phantom.json").exists():
        return _load_cached(folder)

    mesh = o3d.io.read_triangle_mesh(str(mesh_path))
    if len(mesh.triangles) == 0:
        raise MeshError(f"mesh file {mesh_path.name}: no triangles could be read")
    mesh.scale(scale, center=(0.0, 0.0, 0.0))
    mesh = clean(mesh)
    check_watertight(mesh, f"mesh file {mesh_path.name}")
    branches, start_s, targets = _read_centerline(centerline_path, scale)

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    for bi, (bname, cl, _) in enumerate(branches):
        sd = scene.compute_signed_distance(o3d.core.Tensor(cl.points.astype(np.float32))).numpy()
        outside = np.nonzero(sd > 0)[0]
        if len(outside):
            p = cl.points[outside[0]] / scale
            raise CenterlineError(f"centerline point {outside[0]} of branch '{bname}' at "
                                  f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) {units} lies outside the mesh")
        if np.all(cl.radius <= 0):      # no radius given: the distance to the wall
            branches[bi] = (bname, Centerline(cl.points, np.abs(sd).astype(np.float64)), branches[bi][2])
    spec = shapes.LumenSpec(branches, [shapes.no_folds] * len(branches), start_s, 0.8 * float(branches[0][1].radius[0]),
                            targets or [(i, -0.004) for i in range(len(branches))
                                        if all(b[2] != i for b in branches)],
                            max(0.005, float(np.median(branches[0][1].radius))), "custom")
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    pts = np.concatenate([b[1].points for b in branches])
    f = orient_inward(v, f, pts)
    uv = corner_uvs(v, f, _samples(spec))
    return _store(folder, name, 0, {"mesh": str(mesh_path), "centerline": str(centerline_path), "units": units},
                  spec, v, f, uv)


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
            start = float(d["start_s"]) * scale if "start_s" in d else min(0.02, 0.1 * branches[0][1].length)
            return branches, start, targets
        rows = _table_rows(path)
    except (ValueError, KeyError, TypeError, IndexError, json.JSONDecodeError) as e:
        raise CenterlineError(f"centerline file {path.name}: cannot parse ({e})") from None
    if rows.shape[1] not in (3, 4) or len(rows) < 2:
        raise CenterlineError(f"centerline file {path.name}: expected rows of x,y,z[,radius] (at least two)")
    pts = rows[:, :3] * scale
    r = rows[:, 3] * scale if rows.shape[1] == 4 else np.zeros(len(rows))
    cl = Centerline(pts, r)
    return [("path", cl.resampled(0.5e-3), None)], min(0.02, 0.1 * cl.length), []
