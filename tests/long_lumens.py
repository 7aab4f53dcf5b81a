"""Long, tortuous lumens written here by methods of their own, not by the project's
generator (`twin.phantoms.user_like`, sine S-curves in one plane swept on its centerline's
frames): what another lab's tools would hand the twin. Two families, paths of 1 m and more,
swinging at least 45 degrees off the entry axis in two planes, with a stenosis to 60 % of
the radius:

- `spline_tube`: a cubic spline (scipy) through control points that zig-zag in x and y,
  swept with rotation-minimising frames (the double-reflection method of Wang et al. 2008)
  and written as binary STL in metres by struct, with a CSV centerline (x, y, z, r) in metres.
- `arc_tube`: a chain of constant-curvature arcs (a colon's flexures), each turning in a
  plane of its own, swept with frames projected from a fixed up vector and written as an
  OBJ in mm with quads, with a header-less CSV centerline in mm.

Both are closed at the far end and open at the entry."""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline


def _stenosis(s_mm: np.ndarray, radius_mm: float, depth: float, at_mm: float, width_mm: float = 20.0) -> np.ndarray:
    return radius_mm * (1 - depth * np.exp(-0.5 * ((s_mm - at_mm) / (width_mm / 4)) ** 2))


def _arc_length(p: np.ndarray) -> np.ndarray:
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _resample(p: np.ndarray, step_mm: float) -> np.ndarray:
    s = _arc_length(p)
    t = np.arange(0.0, s[-1], step_mm)
    return np.column_stack([np.interp(t, s, p[:, a]) for a in range(3)])


def spline_path(length_mm: float = 1050.0, swing_mm: float = 70.0, seed: int = 0) -> np.ndarray:
    """[N, 3] mm, 1 mm apart: a spline through control points 75 mm apart along z that swing
    +-`swing_mm` in x and y out of phase, with a straight 40 mm entry."""
    rng = np.random.default_rng(seed)
    z = np.arange(0.0, 1.2 * length_mm, 75.0)
    k = np.arange(len(z))
    x = swing_mm * np.sin(k * 1.3) * (k > 0) + rng.uniform(-8, 8, len(z)) * (k > 0)
    y = swing_mm * np.cos(k * 0.9 + 0.5) * (k > 0) - swing_mm * np.cos(0.5) * (k > 0)
    ctrl = np.column_stack([x, y, z + 40.0 * (k > 0)])
    ctrl = np.vstack([[0.0, 0.0, 0.0], [0.0, 0.0, 40.0], ctrl[1:]])
    u = _arc_length(ctrl)
    fine = CubicSpline(u, ctrl, bc_type=((1, [0.0, 0.0, 1.0]), "natural"))(np.linspace(0, u[-1], 20000))
    p = _resample(fine, 1.0)
    return p[:int(length_mm) + 1]


def arc_path(turns_deg=(60, 55, 70, 50, 65, 60, 55, 60, 50, 65), turn_radius_mm: float = 45.0, straight_mm: float = 70.0,
             step_mm: float = 1.0) -> np.ndarray:
    """[N, 3] mm: straight runs and arcs of `turn_radius_mm`, each arc turning about an axis
    perpendicular to the heading that rotates 100 degrees from arc to arc (so the path
    leaves any one plane)."""
    pos, heading = np.zeros(3), np.array([0.0, 0.0, 1.0])
    side = np.array([1.0, 0.0, 0.0])
    pts = [pos.copy()]

    def run(length):
        nonlocal pos
        for _ in range(int(round(length / step_mm))):
            pos = pos + heading * step_mm
            pts.append(pos.copy())

    run(straight_mm)
    for i, turn in enumerate(turns_deg):
        axis = np.cross(heading, side)
        axis /= np.linalg.norm(axis)
        dphi = step_mm / turn_radius_mm
        for _ in range(int(round(np.radians(turn) / dphi))):
            heading = _rotate(heading, axis, dphi)
            side = _rotate(side, axis, dphi)
            pos = pos + heading * step_mm
            pts.append(pos.copy())
        side = _rotate(side, heading, np.radians(100.0))        # the next arc turns in another plane
        run(straight_mm * (0.6 if i % 2 else 1.0))
    return np.asarray(pts)


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    return v * np.cos(angle) + np.cross(a, v) * np.sin(angle) + a * np.dot(a, v) * (1 - np.cos(angle))


def off_axis_deg(p: np.ndarray) -> float:
    """The largest angle between the path's heading and the entry axis (+z)."""
    d = np.diff(p, axis=0)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return float(np.degrees(np.arccos(np.clip(d[:, 2], -1, 1))).max())


def rmf_frames(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-minimising normals and binormals along `p` (double reflection)."""
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    r = np.cross(t[0], [0.0, 1.0, 0.0] if abs(t[0][1]) < 0.9 else [1.0, 0.0, 0.0])
    r /= np.linalg.norm(r)
    rs = [r]
    for i in range(len(p) - 1):
        v1 = p[i + 1] - p[i]
        c1 = v1 @ v1
        rl = r - (2 / c1) * (v1 @ r) * v1
        tl = t[i] - (2 / c1) * (v1 @ t[i]) * v1
        v2 = t[i + 1] - tl
        c2 = v2 @ v2
        r = rl - (2 / c2) * (v2 @ rl) * v2 if c2 > 1e-18 else rl
        rs.append(r)
    n = np.asarray(rs)
    return n, np.cross(t, n)


def up_frames(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Frames from a fixed up vector projected off the heading (a CAD sweep's simplest)."""
    t = np.gradient(p, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    up = np.where(np.abs(t[:, 1:2]) < 0.95, [[0.0, 1.0, 0.0]], [[1.0, 0.0, 0.0]])
    n = up - (up * t).sum(1, keepdims=True) * t
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.cross(t, n)


def _rings(p, r, frames, segments):
    n, b = frames
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    return p[:, None] + r[:, None, None] * (np.cos(ang)[None, :, None] * n[:, None] + np.sin(ang)[None, :, None] * b[:, None])


def _write_binary_stl(path: Path, tris: np.ndarray) -> None:
    """`tris` [F, 3, 3] in the file's units."""
    nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-30
    with path.open("wb") as fh:
        fh.write(b"long lumen, spline family".ljust(80, b" "))
        fh.write(struct.pack("<I", len(tris)))
        for nn, t in zip(nrm.astype("<f4"), tris.astype("<f4")):
            fh.write(nn.tobytes() + t.tobytes() + b"\0\0")


def spline_tube(out: Path, radius_mm: float = 9.0, stenosis: float = 0.4, seed: int = 0,
                length_mm: float = 1050.0) -> tuple[Path, Path, np.ndarray]:
    """(STL in m, CSV in m, path mm): the spline family, a stenosis to 1 - `stenosis` of the
    radius at 45 % of the length."""
    p = spline_path(length_mm, seed=seed)
    s = _arc_length(p)
    r = _stenosis(s, radius_mm, stenosis, 0.45 * s[-1])
    ring = _rings(p, r, rmf_frames(p), 32)
    m = len(p)
    tris = []
    for i in range(m - 1):
        for j in range(32):
            a, b, c, d = ring[i, j], ring[i, (j + 1) % 32], ring[i + 1, (j + 1) % 32], ring[i + 1, j]
            tris += [(a, b, c), (a, c, d)]
    for j in range(32):             # the far end closed by a fan
        tris.append((p[-1], ring[-1, (j + 1) % 32], ring[-1, j]))
    out.mkdir(parents=True, exist_ok=True)
    mesh, cl = out / f"spline-{seed}.stl", out / f"spline-{seed}.csv"
    _write_binary_stl(mesh, np.asarray(tris) * 1e-3)
    rows = np.column_stack([p, r])[::2] * 1e-3
    cl.write_text("x,y,z,r\n" + "\n".join(",".join(f"{v:.6f}" for v in row) for row in rows) + "\n")
    return mesh, cl, p


def arc_tube(out: Path, radius_mm: float = 10.0, stenosis: float = 0.4, turns_deg=(60, 55, 70, 50, 65, 60, 55, 60, 50, 65),
             name: str = "arcs") -> tuple[Path, Path, np.ndarray]:
    """(OBJ in mm, CSV in mm without a header, path mm): the arc family, a stenosis to
    1 - `stenosis` of the radius at 55 % of the length."""
    p = arc_path(turns_deg)
    s = _arc_length(p)
    r = _stenosis(s, radius_mm, stenosis, 0.55 * s[-1])
    ring = _rings(p[::2], r[::2], up_frames(p[::2]), 28)
    m = len(ring)
    lines = [f"v {x:.4f} {y:.4f} {z:.4f}" for x, y, z in ring.reshape(-1, 3)]
    lines.append("v {:.4f} {:.4f} {:.4f}".format(*p[::2][-1]))
    for i in range(m - 1):
        for j in range(28):     # quads, 1-based
            a, b = i * 28 + j + 1, i * 28 + (j + 1) % 28 + 1
            lines.append(f"f {a} {b} {b + 28} {a + 28}")
    end = m * 28 + 1
    for j in range(28):
        lines.append(f"f {end} {(m - 1) * 28 + j + 1} {(m - 1) * 28 + (j + 1) % 28 + 1}")
    out.mkdir(parents=True, exist_ok=True)
    mesh, cl = out / f"{name}.obj", out / f"{name}.csv"
    mesh.write_text("# long lumen, arc family\n" + "\n".join(lines) + "\n")
    cl.write_text("\n".join(f"{x:.3f},{y:.3f},{z:.3f},{rr:.3f}" for (x, y, z), rr in zip(p[::2], r[::2])) + "\n")
    return mesh, cl, p
