"""Lumen meshes as users bring them, for tests and the docs' example: a tube swept along a
centerline (a CAD export: rings of vertices, the entry capped or open, faces either way)
or the surface of a voxel mask (a CT segmentation: marching cubes of a binary volume,
voxel staircase and noise left in, the ends cut open or left round), straight, S-curved,
narrowed or branched, written as OBJ, STL (binary or ASCII) or PLY in mm or m with the
centerline beside it (CSV with a header, or JSON with branches). Nothing here is used by
the twin itself: `twin.phantoms.load_custom` must take these files as it takes anyone's.

    python -m twin.phantoms.user_like --shape s-curve --style ct --out DIR
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import open3d as o3d
from scipy.ndimage import gaussian_filter
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from twin.centerline import Centerline


@dataclass(frozen=True)
class LumenShape:
    """A lumen's centerline and radius, in mm. The path runs along +z from the origin."""

    length_mm: float = 200.0
    radius_mm: float = 7.0
    amplitude_mm: float = 0.0       # S-curve: lateral sine offset x = A sin(2 pi z / wavelength)
    wavelength_mm: float = 160.0
    stenosis: float = 0.0           # share of the radius lost at the narrowest point ...
    stenosis_at: float = 0.55       # ... at this share of the length ...
    stenosis_mm: float = 12.0       # ... over about this length (Gaussian, sd = length / 4)
    branch_deg: float = 0.0         # > 0: a bifurcation at 55 % of the length, two daughters this far off axis
    branch_radius_mm: float = 5.5
    kink_deg: float = 0.0           # > 0: halfway, the path turns this far ...
    kink_radius_mm: float = 5.0     # ... on an arc of this radius

    def branches(self, step_mm: float = 1.0) -> list[tuple[np.ndarray, np.ndarray, int | None]]:
        """[(points [N,3] mm, radius [N] mm, parent)], the root first."""
        trunk = self.length_mm * (0.55 if self.branch_deg else 1.0)
        z = np.arange(0.0, trunk + 1e-9, step_mm)
        x = self.amplitude_mm * np.sin(2 * np.pi * z / self.wavelength_mm)
        if self.kink_deg:       # straight, an arc in the x-z plane, straight on
            half, arc = self.length_mm / 2, np.radians(self.kink_deg) * self.kink_radius_mm
            a = np.clip((z - half) / self.kink_radius_mm, 0, np.radians(self.kink_deg))
            rest = np.clip(z - half - arc, 0, None)
            x = self.kink_radius_mm * (1 - np.cos(a)) + rest * np.sin(a[-1])
            z = np.minimum(z, half) + self.kink_radius_mm * np.sin(a) + rest * np.cos(a[-1])
        pts = np.column_stack([x, np.zeros_like(z), z])
        sd = self.stenosis_mm / 4
        r = self.radius_mm * (1 - self.stenosis * np.exp(-0.5 * ((z - self.stenosis_at * self.length_mm) / sd) ** 2))
        out = [(pts, r, None)]
        if self.branch_deg:
            a = np.radians(self.branch_deg)
            t = np.arange(step_mm, self.length_mm - trunk + 1e-9, step_mm)
            for side in (-1.0, 1.0):
                # leave the trunk's end along it, turning out over the first 20 mm
                turn = a * np.clip(t / 20.0, 0, 1)
                d = np.column_stack([side * np.sin(turn), np.zeros_like(t), np.cos(turn)])
                p = pts[-1] + np.cumsum(d * step_mm, axis=0)
                out.append((p, np.full(len(t), self.branch_radius_mm), 0))
        return out


SHAPES = {
    "straight": LumenShape(),
    # S-curves of rising tortuosity: the path swings 13, 25 and 35 deg off its axis
    "s-curve": LumenShape(amplitude_mm=6.0),
    "s-curve-2": LumenShape(amplitude_mm=12.0),
    "s-curve-3": LumenShape(amplitude_mm=18.0),
    "stenosis": LumenShape(amplitude_mm=8.0, stenosis=0.35),
    "bifurcation": LumenShape(length_mm=180.0, branch_deg=30.0),
    # longer than the phantoms: 620 mm (a scope of 600 mm cannot reach its end), and 1 m
    # (more tube than one PyBullet body holds, `twin.scope.MAX_LINKS`)
    "long": LumenShape(length_mm=620.0),
    "long-1m": LumenShape(length_mm=1000.0),
    # lumens the scope cannot pass
    "too-narrow": LumenShape(stenosis=0.7),
    "kink": LumenShape(radius_mm=5.0, kink_deg=90.0, kink_radius_mm=4.0),
}


def swept_mesh(points: np.ndarray, radius: np.ndarray, segments: int = 36, cap_entry: bool = True,
               cap_end: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Rings of `segments` vertices around one path, joined into a tube; each end capped by
    a fan or left open. Faces point out of the lumen, as most CAD tools write them."""
    _, n, b = Centerline(points * 1e-3, radius * 1e-3).frames()
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.cos(ang)[None, :, None] * n[:, None] + np.sin(ang)[None, :, None] * b[:, None]
    v = (points[:, None] + radius[:, None, None] * ring).reshape(-1, 3)
    f = []
    for i in range(len(points) - 1):
        for j in range(segments):
            a, c = i * segments + j, i * segments + (j + 1) % segments
            f += [(a, c, a + segments), (c, c + segments, a + segments)]
    for end, cap in ((0, cap_entry), (len(points) - 1, cap_end)):
        if cap:
            centre = len(v)
            v = np.vstack([v, points[end]])
            for j in range(segments):
                a, c = end * segments + j, end * segments + (j + 1) % segments
                f.append((centre, c, a) if end == 0 else (centre, a, c))
    return v, np.asarray(f)


def voxel_mesh(branches, voxel_mm: float = 0.8, noise_mm: float = 0.4, open_entry: bool = False,
               seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The surface of a segmented volume: voxels within the (noisy) radius of the
    centerline are lumen, and marching cubes meshes the mask as it is, staircase and all.
    `open_entry`: the volume is cut at z = 0, so the lumen's entry is an open boundary."""
    pts = np.concatenate([p for p, _, _ in branches])
    rad = np.concatenate([r for _, r, _ in branches])
    pad = rad.max() + 3 * voxel_mm
    lo, hi = pts.min(0) - pad, pts.max(0) + pad
    if open_entry:
        lo[2] = 0.0
    shape = np.ceil((hi - lo) / voxel_mm).astype(int) + 1
    axes = [lo[a] + voxel_mm * np.arange(shape[a]) for a in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    d, i = cKDTree(pts).query(grid, distance_upper_bound=pad * 2)
    i = np.minimum(i, len(pts) - 1)
    noise = gaussian_filter(np.random.default_rng(seed).normal(0, 1, shape), 2.0)
    noise *= noise_mm / (noise.std() + 1e-12)
    inside = (d - rad[i]).reshape(shape) < noise
    inside = np.pad(inside, 1)          # closed where the volume ends, open (below) at the entry
    if open_entry:
        inside[:, :, 0] = inside[:, :, 1]
    verts, faces, _, _ = marching_cubes(inside.astype(np.float32), level=0.5, spacing=(voxel_mm,) * 3)
    verts = verts + lo - voxel_mm
    if open_entry:          # what lies at the cut is the cut's face, not wall: drop it
        at_cut = verts[faces][..., 2].max(axis=1) <= 0.5 * voxel_mm
        faces = faces[~at_cut]
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts), o3d.utility.Vector3iVector(faces))
    mesh = mesh.remove_duplicated_vertices().remove_unreferenced_vertices()
    return np.asarray(mesh.vertices), np.asarray(mesh.triangles)


def write_mesh(path: Path, v_mm: np.ndarray, f: np.ndarray, units: str = "mm", flip: bool = False,
               ascii: bool = False) -> Path:
    """OBJ, STL or PLY by the suffix; `flip` turns every face the other way."""
    v, f = v_mm * (1e-3 if units == "m" else 1.0), (f[:, ::-1] if flip else f)
    if ascii and path.suffix.lower() == ".stl":         # open3d writes binary STL only
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-30
        facets = "".join(f"facet normal {a:e} {b:e} {c:e}\n outer loop\n"
                         + "".join(f"  vertex {x:e} {y:e} {z:e}\n" for x, y, z in v[tri]) + " endloop\nendfacet\n"
                         for (a, b, c), tri in zip(n, f))
        path.write_text(f"solid lumen\n{facets}endsolid lumen\n")
        return path
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(f))
    if path.suffix.lower() != ".obj":
        mesh.compute_triangle_normals()
    if not o3d.io.write_triangle_mesh(str(path), mesh, write_ascii=ascii):
        raise OSError(f"could not write {path}")
    return path


def write_centerline(path: Path, branches, units: str = "mm", target_back_mm: float = 6.0) -> Path:
    """CSV with a header (one path) or JSON (branches, a target near each distal end)."""
    k = 1e-3 if units == "m" else 1.0
    if path.suffix.lower() == ".csv":
        if len(branches) != 1:
            raise ValueError("a CSV centerline holds one path; write JSON for branches")
        pts, r, _ = branches[0]
        rows = "".join(f"{x * k:.6g},{y * k:.6g},{z * k:.6g},{rr * k:.6g}\n" for (x, y, z), rr in zip(pts, r))
        path.write_text("x,y,z,radius\n" + rows)
        return path
    d = {"branches": [{"name": f"branch{i}", "points": (p * k).tolist(), "radius": (r * k).tolist(),
                       "parent": parent} for i, (p, r, parent) in enumerate(branches)],
         "targets": [[i, (np.linalg.norm(np.diff(p, axis=0), axis=1).sum() - target_back_mm) * k]
                     for i, (p, _, _) in enumerate(branches) if i > 0 or len(branches) == 1]}
    path.write_text(json.dumps(d))
    return path


def make(shape: str, style: str, out: Path, fmt: str = "stl", units: str = "mm", cap_entry: bool = True,
         flip: bool = False, ascii: bool = False, seed: int = 0) -> tuple[Path, Path]:
    """A lumen of `SHAPES[shape]` as `style` 'cad' (swept) or 'ct' (voxel mask): (mesh, centerline)."""
    branches = SHAPES[shape].branches()
    if style == "cad":
        if len(branches) > 1:
            raise ValueError("a swept tube has one path; use style 'ct' for a bifurcation")
        v, f = swept_mesh(branches[0][0], branches[0][1], cap_entry=cap_entry)
    else:
        v, f = voxel_mesh(branches, open_entry=not cap_entry, seed=seed)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{shape}-{style}{'' if cap_entry else '-open'}{'-flipped' if flip else ''}"
    mesh = write_mesh(out / f"{stem}.{fmt}", v, f, units, flip, ascii)
    cl = write_centerline(out / f"{stem}-centerline.{'csv' if len(branches) == 1 else 'json'}", branches, units)
    return mesh, cl


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m twin.phantoms.user_like", description=__doc__.split("\n\n")[0])
    p.add_argument("--shape", choices=sorted(SHAPES), default="s-curve")
    p.add_argument("--style", choices=("cad", "ct"), default="ct")
    p.add_argument("--format", choices=("obj", "stl", "ply"), default="stl")
    p.add_argument("--units", choices=("mm", "m"), default="mm")
    p.add_argument("--open-entry", action="store_true")
    p.add_argument("--flip", action="store_true", help="faces the other way")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    mesh, cl = make(a.shape, a.style, a.out, a.format, a.units, not a.open_entry, a.flip)
    print(f"{mesh}\n{cl}")


if __name__ == "__main__":
    main()
