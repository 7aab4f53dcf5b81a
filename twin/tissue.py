"""The wall the camera sees, yielding where the scope presses it.

The contact model (`WallConfig`) lets the scope sink into the static collision mesh by
the indentation F / stiffness; the camera draws the visual mesh. Here the visual mesh's
vertices near each contact move along the push by that contact's indentation times a
smooth radial falloff w(r) = (1 - (r / R)^2)^2 (R = `TissueConfig.dent_radius_mm`): the
whole indentation at the contact, so the drawn wall meets the scope where the solver put
it, and zero slope at the rim, so the patch blends into the wall around it. Under
several contacts a vertex takes the deepest (contacts of one press lie within a few mm
of each other: summing them would double the dent).

A dent is a row `[point (3), push direction (3), depth]` in metres: the contact point on
the undeformed wall, the unit direction into the tissue, the indentation."""

from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
from pathlib import Path

import numpy as np

DENT_COLUMNS = 7


def no_dents() -> np.ndarray:
    return np.zeros((0, DENT_COLUMNS))


def falloff(r: np.ndarray, radius: float) -> np.ndarray:
    """(1 - (r / R)^2)^2 inside R, 0 outside."""
    x = np.clip(np.asarray(r) / radius, 0.0, 1.0)
    return (1.0 - x * x) ** 2


def in_view(dents: np.ndarray, radius: float, eye: np.ndarray, forward: np.ndarray, half_angle_rad: float,
            far_m: float) -> np.ndarray:
    """The dents whose patch (a ball of `radius` about the contact) reaches into the
    camera's cone (`half_angle_rad`: to the frame's corner): a press along the shaft behind
    the tip changes nothing the camera sees, and its patch need not be drawn."""
    if len(dents) == 0:
        return dents
    rel = dents[:, :3] - eye
    dist = np.maximum(np.linalg.norm(rel, axis=1), 1e-12)
    off_axis = np.arccos(np.clip(rel @ forward / dist, -1.0, 1.0))
    reach = np.arcsin(np.clip(radius / dist, 0.0, 1.0))
    return dents[(dist < radius) | ((off_axis - reach < half_angle_rad) & (dist < far_m + radius))]


def displacement(points: np.ndarray, dents: np.ndarray, radius: float) -> np.ndarray:
    """Per point [N, 3] its displacement [N, 3] in metres under `dents` [K, 7]."""
    out = np.zeros_like(points, dtype=np.float64)
    best = np.zeros(len(points))
    for d in np.asarray(dents, dtype=np.float64).reshape(-1, DENT_COLUMNS):
        amount = d[6] * falloff(np.linalg.norm(points - d[:3], axis=1), radius)
        deeper = amount > best
        best[deeper] = amount[deeper]
        out[deeper] = amount[deeper, None] * d[3:6]
    return out


# a triangle with optional texture (and normal) indices; an OBJ whose faces all match is
# read by the regular expression engine, about ten times as fast as line by line in Python
_TRIANGLE = re.compile(r"^f (\d+)(?:/(\d*))?\S* (\d+)(?:/(\d*))?\S* (\d+)(?:/(\d*))?\S*[ \t\r]*$", re.M)


def _read_obj(path: Path):
    """(vertices [V][3], texture coordinates [N][2], the source's v and vt lines, faces
    [T][3] of (vertex, texture coordinate or -1), 0-based, polygons fanned)."""
    text = path.read_text()
    lines = {"v": re.findall(r"^v [^\r\n]*", text, re.M), "vt": re.findall(r"^vt [^\r\n]*", text, re.M)}
    tris = _TRIANGLE.findall(text)
    if len(tris) == len(re.findall(r"^f ", text, re.M)):
        idx = np.array([x or "0" for t in tris for x in t], dtype=np.int64).reshape(-1, 3, 2) - 1
        v = np.array(re.findall(r"^v +(\S+) +(\S+) +(\S+)", text, re.M), dtype=np.float64).reshape(-1, 3)
        vt = np.array(re.findall(r"^vt +(\S+) +(\S+)", text, re.M), dtype=np.float64).reshape(-1, 2)
        if len(v) == len(lines["v"]) and len(vt) == len(lines["vt"]):
            return v, vt, lines, idx
    v, vt, faces = [], [], []
    for line in text.splitlines():
        head, _, rest = line.partition(" ")
        if head in ("v", "vt"):
            (v if head == "v" else vt).append([float(x) for x in rest.split()[:3 if head == "v" else 2]])
        elif head == "f":
            refs = [(c.split("/") + [""])[:2] for c in rest.split()]
            idx = [(int(a) - 1, int(b) - 1 if b else -1) for a, b in refs]
            faces += [(idx[0], idx[k], idx[k + 1]) for k in range(1, len(idx) - 1)]   # fans
    return v, vt, lines, faces


class LumenMesh:
    """The lumen's visual OBJ as vertices, texture coordinates and triangles, split into
    tiles of about `tile_mm` (by triangle centroid) for a renderer that cannot change a
    loaded mesh: it swaps a dented tile for a displaced copy."""

    def __init__(self, path: str | Path, tile_mm: float = 16.0):
        v, vt, lines, faces = _read_obj(Path(path))
        f = np.asarray(faces, dtype=np.int64)               # [T, 3, 2]: vertex, texture coordinate
        self.vertices = np.asarray(v, dtype=np.float64)    # [V, 3] m
        self.uv = np.asarray(vt, np.float32) if len(vt) else np.zeros((1, 2), np.float32)
        self.faces, self.face_uv = f[..., 0], np.maximum(f[..., 1], 0)
        self._lines = lines
        cell = np.floor(self.vertices[self.faces].mean(1) / (tile_mm * 1e-3)).astype(np.int64)
        _, tile_of = np.unique(cell, axis=0, return_inverse=True)
        self.tile_of_face = tile_of.reshape(-1)
        self.tiles = [np.flatnonzero(self.tile_of_face == k) for k in range(self.tile_of_face.max() + 1)]
        self._tree = None           # the vertices' k-d tree, made at the first dent

    def corners(self, vertices: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Positions [3T, 3] and texture coordinates [3T, 2] of every triangle corner (float32)."""
        v = self.vertices if vertices is None else vertices
        return (v[self.faces].reshape(-1, 3).astype(np.float32),
                self.uv[self.face_uv].reshape(-1, 2))

    def dented(self, dents: np.ndarray, radius: float, vertices: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """(vertices [V, 3] under the dents, indices of the tiles that moved); `vertices`:
        where the wall is when it is not at rest (a moving wall), default the rest mesh."""
        base = self.vertices if vertices is None else vertices
        if len(dents) == 0:
            return base, np.zeros(0, np.int64)
        near = np.zeros(len(base), bool)
        if vertices is None:
            if self._tree is None:
                from scipy.spatial import cKDTree    # 0.3 s to import: only a dent needs it

                self._tree = cKDTree(self.vertices)
            for idx in self._tree.query_ball_point(dents[:, :3], radius):
                near[idx] = True
        else:
            for d in dents:
                near |= np.linalg.norm(base - d[:3], axis=1) < radius
        v = base.copy()
        v[near] += displacement(base[near], dents, radius)
        moved = near[self.faces].any(1)
        return v, np.unique(self.tile_of_face[moved])

    def write_tile(self, k: int, path: Path, vertices: np.ndarray | None = None, material: str | None = None) -> None:
        """Tile `k` as an OBJ: the source's own lines where undisplaced (the renderer then
        parses the same numbers as from the whole mesh), `vertices` (m) where given;
        `material`: an MTL file beside it whose first material it uses."""
        faces, fuv = self.faces[self.tiles[k]], self.face_uv[self.tiles[k]]
        used_v, fv = np.unique(faces, return_inverse=True)
        used_t, ft = np.unique(fuv, return_inverse=True)
        if vertices is None:
            vlines = [self._lines["v"][i] for i in used_v]
        else:
            vlines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices[used_v]]
        if not self._lines["vt"]:
            tlines, ft = ["vt 0 0"], np.zeros_like(ft)
        else:
            tlines = [self._lines["vt"][i] for i in used_t]
        flines = [f"f {a}/{p}/1 {b}/{q}/1 {c}/{r}/1"
                  for (a, b, c), (p, q, r) in zip(fv.reshape(-1, 3) + 1, ft.reshape(-1, 3) + 1)]
        tmp = path.with_name(f".{path.name}.{os.getpid()}")
        head = [] if material is None else [f"mtllib {material}", "usemtl lumen"]
        tmp.write_text("\n".join(head + vlines + tlines + ["vn 0 0 1"] + flines) + "\n")
        tmp.replace(path)           # atomic: workers building the same tiles never read half a file


TILING_VERSION = 1          # bump when LumenMesh's tiling or write_tile changes: cached tiles are redone


def tile_files(mesh: LumenMesh, mesh_path: Path, tile_mm: float) -> list[Path]:
    """One OBJ per tile of `mesh` (read from `mesh_path`), kept beside it (the phantom cache;
    else in the temp folder) and written again when the mesh or the tiling changed."""
    mesh_path = Path(mesh_path)
    folder = mesh_path.parent / f"{mesh_path.stem}_tiles_{tile_mm:g}mm"
    try:
        folder.mkdir(exist_ok=True)
    except OSError:
        key = hashlib.sha1(str(mesh_path.resolve()).encode()).hexdigest()[:12]     # the same in every process
        folder = Path(tempfile.gettempdir()) / f"endolift-tiles-{key}-{mesh_path.stem}-{tile_mm:g}mm"
        folder.mkdir(exist_ok=True)
    stamp = {"mesh_sha1": hashlib.sha1(mesh_path.read_bytes()).hexdigest(), "tiles": len(mesh.tiles),
             "version": TILING_VERSION}
    paths = [folder / f"tile_{k:04d}.obj" for k in range(len(mesh.tiles))]
    manifest = folder / "tiles.json"
    if not manifest.is_file() or json.loads(manifest.read_text()) != stamp:
        for k, path in enumerate(paths):
            mesh.write_tile(k, path)
        tmp = manifest.with_name(f".tiles.json.{os.getpid()}")
        tmp.write_text(json.dumps(stamp))
        tmp.replace(manifest)
    return paths
