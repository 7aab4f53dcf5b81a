"""Building, caching and loading the procedural phantoms by name (a user's own mesh:
custom.py, through the same cache)."""

from __future__ import annotations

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

from twin import centerline as centerline_mod, vector
from twin.errors import TwinError, UnknownPhantomError
from twin.phantoms import meshing, shapes, texture
from twin.phantoms.meshing import STAGES, build_mesh, open_entry, write_obj
from twin.phantoms.model import Branch, Phantom, Region
from twin.phantoms.texture import mucosa_texture

# The cache key includes the source of the modules that decide the geometry, so an
# edited generator never serves a stale mesh.
_GEOMETRY_SOURCES = (centerline_mod, vector, shapes, meshing, texture, sys.modules[__name__])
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


def _store(folder: Path, name, seed, params, spec: shapes.LumenSpec, v, f, uv, entry_slab_m: float = 0.0,
           start_bend_max_deg: float | None = None) -> Phantom:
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
                 tuple(target_branches), seed, params, start_bend_max_deg)
    write_obj(ph.collision_path, v, open_entry(v, f, ph.entry_point, ph.entry_direction, entry_slab_m), None)
    ph.save(tmp)
    try:
        tmp.rename(folder)          # atomic: a half-built cache entry is never read
    except OSError:                 # another process built it meanwhile
        shutil.rmtree(tmp, ignore_errors=True)
    return _load_cached(folder)


def _load_cached(folder: Path) -> Phantom:
    return Phantom.from_json(json.loads((folder / "phantom.json").read_text()), folder)
