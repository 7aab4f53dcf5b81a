"""Procedural lumen geometry: centerlines, radius profiles and wall folds for the
colon, the bronchial tree and the stomach. Everything is drawn from one seeded RNG,
so a (name, seed, params) triple always gives the same phantom.

Each generator returns a `LumenSpec`: branches with their base radius (what the
demonstrator and the task checks use) plus a fold function that modulates the wall
around that radius (what the mesh gets)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from twin.centerline import Centerline, smooth_curve
from twin.errors import CenterlineError
from twin.vector import norm

MM = 1e-3
SAMPLE_M = 0.5 * MM

# fold(s_along_branch [K], theta [K], base_radius [K]) -> wall radius [K]
FoldFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


@dataclass
class LumenSpec:
    branches: list[tuple[str, Centerline, int | None]]
    folds: list[FoldFn]
    start_s_m: float                 # start region centre, arc length on the root
    start_radius_m: float
    targets: list[tuple[int, float]]   # (branch, arc length on it; negative = from its end)
    target_radius_m: float
    texture_style: str


def no_folds(s, theta, r):
    return r


def _check_clearance(curves: list[np.ndarray], radii: list[np.ndarray], related: Callable[[int, int], bool],
                     margin: float) -> bool:
    """True when unrelated branches (and distant parts of one branch) keep their walls apart."""
    from scipy.spatial import cKDTree

    for i, (ci, ri) in enumerate(zip(curves, radii)):
        si = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(ci, axis=0), axis=1))])
        tree = cKDTree(ci)
        # self-clearance: points far apart along the curve must be far apart in space
        pairs = tree.query_pairs(2 * ri.max() + margin, output_type="ndarray")
        if len(pairs) and np.any(np.abs(si[pairs[:, 0]] - si[pairs[:, 1]]) > np.pi * (2 * ri.max() + margin)):
            return False
        for j in range(i + 1, len(curves)):
            if related(i, j):
                continue
            d, _ = tree.query(curves[j], k=1)
            if np.any(d < ri.max() + radii[j].max() + margin):
                return False
    return True


def colon(rng: np.random.Generator, length_mm: float = 420.0, radius_mm: float = 14.0,
          fold_depth: float = 0.32, fold_period_mm: float = 24.0,
          widening: tuple[float, float, float] | None = None) -> LumenSpec:
    """Rectum, sigmoid loops, descending colon, splenic flexure and transverse colon,
    laid on a bench (mostly planar), with haustral folds in three rows (taeniae).
    `widening` (centre mm, half-length mm, factor): one stretch of the lumen dilated by
    up to `factor` (a raised cosine along the path), as in a redundant or dilated colon."""
    template = np.array([[0, 0, 0], [45, 0, 0], [85, 18, 6], [100, 58, 0], [80, 95, -6],
                         [92, 135, 0], [135, 160, 6], [185, 150, 0], [225, 120, -6],
                         [265, 130, 0], [290, 170, 6], [300, 215, 0]], dtype=np.float64)
    # a longer straight rectum lets the shaft leave the feeder's guide before it turns
    template[1:, 0] += 25.0
    for _ in range(200):
        ctrl = template.copy()
        ctrl[2:] += rng.normal(0.0, 7.0, size=ctrl[2:].shape) * np.array([1, 1, 0.5])
        pts = smooth_curve(ctrl * MM, SAMPLE_M)
        cl = Centerline(pts, np.full(len(pts), radius_mm * MM))
        cl = cl.truncated(0.0, length_mm * MM).resampled(SAMPLE_M)
        s = cl.s
        # anal canal narrower, then a slow variation of the lumen along the colon
        base = radius_mm * MM * (1.0 + 0.12 * np.sin(2 * np.pi * s / 0.15 + rng.uniform(0, 6.28)))
        base *= np.clip(0.62 + 0.38 * s / 0.04, 0.62, 1.0)
        if widening is not None:
            centre, half, factor = (widening[0] * MM, widening[1] * MM, widening[2])
            window = 0.5 + 0.5 * np.cos(np.pi * np.clip((s - centre) / half, -1.0, 1.0))
            base *= 1.0 + (factor - 1.0) * window
        cl = Centerline(cl.points, base)
        if _check_clearance([cl.points], [cl.radius], lambda i, j: True, 8 * MM):
            break
    else:  # pragma: no cover - the template is wide enough
        raise CenterlineError("colon: could not draw a self-avoiding centerline for this seed")
    phase = rng.uniform(0, 2 * np.pi)
    period = fold_period_mm * MM

    def folds(s, theta, r):
        ridge = (0.5 + 0.5 * np.cos(2 * np.pi * s / period + phase)) ** 6
        taeniae = 0.65 + 0.35 * np.cos(3 * theta)
        active = np.clip((s - 0.05) / 0.02, 0.0, 1.0)    # no folds in the rectum entry
        return r * (1.0 - fold_depth * ridge * taeniae * active)

    return LumenSpec([("colon", cl, None)], [folds], start_s_m=0.03, start_radius_m=12 * MM,
                     targets=[(0, -0.02)], target_radius_m=16 * MM, texture_style="colon")


def wide_colon(rng: np.random.Generator, min_factor: float = 1.7, max_factor: float = 2.4) -> LumenSpec:
    """The colon with one dilated stretch somewhere along the sigmoid and descending
    colon, up to 1.7-2.4 times as wide (24-34 mm radius): a colon variation for training,
    with a lumen far wider than the 14 mm colon ever shows. Its place, length and width
    are drawn from the seed, then the colon as `colon` draws it."""
    widening = (rng.uniform(120.0, 320.0), rng.uniform(40.0, 70.0), rng.uniform(min_factor, max_factor))
    return colon(rng, widening=widening)


def lung(rng: np.random.Generator, generations: int = 3, trachea_mm: float = 105.0,
         trachea_radius_mm: float = 9.0, taper: float = 0.85) -> LumenSpec:
    """Trachea and a dichotomous bronchial tree, each generation rotated 90 degrees about
    its parent (as real airways are), radii tapering by `taper` per generation."""
    if generations < 3:
        raise CenterlineError("lung: at least three generations of branching are required")
    for _ in range(200):
        branches: list[tuple[str, Centerline, int | None]] = []
        tr = np.array([[0, 0, 0], [trachea_mm * MM, 0, 0]])
        branches.append(("trachea", _straight(tr, trachea_radius_mm * MM), None))
        frontier = [(0, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]), trachea_radius_mm * MM, 1, "")]
        while frontier:
            parent, d, side, r, gen, label = frontier.pop(0)
            if gen > generations:
                continue
            start = branches[parent][1].points[-1]
            for k, sign in enumerate((+1, -1)):
                angle = np.radians(rng.uniform(25, 38) if sign > 0 else rng.uniform(30, 42))
                nd = np.cos(angle) * d + sign * np.sin(angle) * side
                nd /= norm(nd)
                length = (48 if gen == 1 else 38 if gen == 2 else 30) * MM * rng.uniform(0.9, 1.1)
                rr = r * taper
                end = start + nd * length
                mid = start + nd * length * 0.5 + rng.normal(0, 1.0, 3) * MM
                pts = smooth_curve(np.stack([start, mid, end]), SAMPLE_M)
                name = f"{label}{'RL'[k]}" if gen > 1 else ("right_main" if k == 0 else "left_main")
                r_profile = np.linspace(r * 0.95, rr, len(pts))
                branches.append((f"g{gen}_{name}", Centerline(pts, r_profile), parent))
                new_side = np.cross(nd, side)   # rotate the branching plane by 90 degrees
                new_side /= norm(new_side)
                frontier.append((len(branches) - 1, nd, new_side, rr, gen + 1, name[0] if gen == 1 else name))
        curves = [b[1].points for b in branches]
        radii = [b[1].radius for b in branches]
        parents = [b[2] for b in branches]

        def related(i, j):
            return parents[i] == j or parents[j] == i or (parents[i] is not None and parents[i] == parents[j])

        if _check_clearance(curves, radii, related, 3 * MM):
            break
    else:  # pragma: no cover
        raise CenterlineError("lung: could not draw a non-intersecting tree for this seed")
    leaves = [i for i in range(len(branches)) if all(b[2] != i for b in branches)]

    def trachea_rings(s, theta, r):
        # cartilage rings give the trachea its ridged look; the posterior wall is flat
        rings = (0.5 + 0.5 * np.cos(2 * np.pi * s / (4.0 * MM))) ** 4
        posterior = np.clip(-np.sin(theta), 0, 1) ** 2
        return r * (1.0 - 0.05 * rings - 0.12 * posterior)

    folds: list[FoldFn] = [trachea_rings] + [no_folds] * (len(branches) - 1)
    return LumenSpec(branches, folds, start_s_m=0.025, start_radius_m=7 * MM,
                     targets=[(i, -0.010) for i in leaves], target_radius_m=8 * MM, texture_style="lung")


def stomach(rng: np.random.Generator, body_radius_mm: float = 42.0, pylorus_radius_mm: float = 7.5) -> LumenSpec:
    """Esophagus into a J-shaped sac: fundus above the cardia, body down the greater
    curvature, antrum rising to a narrow pylorus and a short duodenal bulb."""
    jitter = lambda a: a + rng.normal(0, 4.0, size=a.shape) * np.array([1, 1, 0.4])  # noqa: E731
    esoph = np.array([[0, 0, 0], [40, 0, 0], [70, -2, 0]], dtype=np.float64)
    body = jitter(np.array([[95, -20, 0], [108, -65, 0], [120, -110, 0], [160, -140, 0],
                            [205, -132, 0], [235, -100, 0]], dtype=np.float64))
    tail = np.array([[252, -72, 0], [262, -58, 0], [275, -50, 0]], dtype=np.float64)
    ctrl = np.vstack([esoph, body, tail]) * MM
    pts = smooth_curve(ctrl, SAMPLE_M)
    cl = Centerline(pts, np.ones(len(pts)))
    s = cl.s
    s_cardia = cl.project(esoph[-1] * MM)[0] + 0.01
    s_pyl = cl.project(tail[0] * MM)[0] + 0.006
    R = body_radius_mm * MM
    prof = np.interp(s, [0, s_cardia - 0.012, s_cardia + 0.03, s_cardia + 0.13, s_pyl - 0.07, s_pyl - 0.012,
                         s_pyl, s_pyl + 0.012, s[-1]],
                     [8.0 * MM, 8.0 * MM, 0.7 * R, R, 0.62 * R, 0.3 * R, pylorus_radius_mm * MM, 11 * MM, 11 * MM])
    main = Centerline(pts, prof)
    fundus_start = main.point_at(s_cardia + 0.02)
    fpts = smooth_curve(np.stack([fundus_start, fundus_start + np.array([8, 22, 0]) * MM,
                                  fundus_start + np.array([4, 40, 0]) * MM]), SAMPLE_M)
    fundus = Centerline(fpts, np.linspace(0.75 * R, 0.7 * R, len(fpts)))

    def rugae(s_, theta, r):
        # longitudinal gastric folds along the greater curvature of body and antrum
        on = np.clip((s_ - (s_cardia + 0.03)) / 0.03, 0, 1) * np.clip((s_pyl - 0.03 - s_) / 0.03, 0, 1)
        ridges = (0.5 + 0.5 * np.cos(7 * theta + 0.8 * np.sin(s_ / 0.02))) ** 8
        return r * (1.0 - 0.09 * on * ridges)

    return LumenSpec([("stomach", main, None), ("fundus", fundus, 0)], [rugae, no_folds],
                     start_s_m=0.025, start_radius_m=7 * MM, targets=[(0, s_pyl - 0.025)],
                     target_radius_m=16 * MM, texture_style="stomach")


def _straight(ends: np.ndarray, radius: float) -> Centerline:
    n = max(2, int(norm(ends[1] - ends[0]) / SAMPLE_M) + 1)
    pts = np.linspace(ends[0], ends[1], n)
    return Centerline(pts, np.full(n, radius))


GENERATORS = {"colon": colon, "colon-wide": wide_colon, "lung": lung, "stomach": stomach}
