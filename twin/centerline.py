"""Centerline polylines: arc length, interpolation, projection, local frames.

Points are in metres, shape [N, 3]; each point carries the lumen radius there."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from twin.vector import dot, norm


@dataclass(frozen=True)
class Centerline:
    points: np.ndarray   # [N, 3] m
    radius: np.ndarray   # [N] m

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=np.float64)
        rad = np.broadcast_to(np.asarray(self.radius, dtype=np.float64), (len(pts),)).copy()
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "radius", rad)
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        object.__setattr__(self, "_s", np.concatenate([[0.0], np.cumsum(seg)]))

    @property
    def s(self) -> np.ndarray:
        """Cumulative arc length at each point, [N] m."""
        return self._s

    @property
    def length(self) -> float:
        return float(self._s[-1])

    def point_at(self, s: float) -> np.ndarray:
        s = float(np.clip(s, 0.0, self.length))
        return np.array([np.interp(s, self._s, self.points[:, k]) for k in range(3)])

    def radius_at(self, s: float) -> float:
        return float(np.interp(np.clip(s, 0.0, self.length), self._s, self.radius))

    def tangent_at(self, s: float, span: float = 0.004) -> np.ndarray:
        a = self.point_at(s - span)
        b = self.point_at(s + span)
        t = b - a
        return t / (norm(t) + 1e-12)

    def project(self, p: np.ndarray) -> tuple[float, float]:
        """Arc length of the closest point on the polyline and the distance to it."""
        a, b = self.points[:-1], self.points[1:]
        ab = b - a
        denom = np.einsum("ij,ij->i", ab, ab) + 1e-18
        t = np.clip(np.einsum("ij,ij->i", p - a, ab) / denom, 0.0, 1.0)
        q = a + ab * t[:, None]
        d = np.linalg.norm(q - p, axis=1)
        i = int(np.argmin(d))
        return float(self._s[i] + t[i] * np.sqrt(denom[i])), float(d[i])

    def resampled(self, step: float) -> "Centerline":
        n = max(2, int(np.ceil(self.length / step)) + 1)
        s = np.linspace(0.0, self.length, n)
        pts = np.stack([np.interp(s, self._s, self.points[:, k]) for k in range(3)], 1)
        return Centerline(pts, np.interp(s, self._s, self.radius))

    def frames(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Parallel-transport frames (tangent, normal, binormal), each [N, 3]."""
        pts = self.points
        t = np.gradient(pts, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-12
        n = np.zeros_like(t)
        ref = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        n0 = np.cross(t[0], ref)
        n[0] = n0 / norm(n0)
        for i in range(1, len(t)):
            v = n[i - 1] - dot(n[i - 1], t[i]) * t[i]
            n[i] = v / (norm(v) + 1e-12)
        b = np.cross(t, n)
        return t, n, b

    def concat(self, other: "Centerline") -> "Centerline":
        """Join another polyline that starts where this one ends (or near it)."""
        o = other.points
        skip = 1 if norm(o[0] - self.points[-1]) < 1e-6 else 0
        return Centerline(np.vstack([self.points, o[skip:]]),
                          np.concatenate([self.radius, other.radius[skip:]]))

    def truncated(self, s_from: float, s_to: float) -> "Centerline":
        s_from, s_to = max(0.0, s_from), min(self.length, s_to)
        inner = (self._s > s_from) & (self._s < s_to)
        pts = np.vstack([self.point_at(s_from), self.points[inner], self.point_at(s_to)])
        rad = np.concatenate([[self.radius_at(s_from)], self.radius[inner], [self.radius_at(s_to)]])
        return Centerline(pts, rad)


def smooth_curve(control: np.ndarray, step: float) -> np.ndarray:
    """Catmull-Rom spline through control points, sampled about every `step` metres."""
    c = np.asarray(control, dtype=np.float64)
    c = np.vstack([2 * c[0] - c[1], c, 2 * c[-1] - c[-2]])
    out = []
    for i in range(1, len(c) - 2):
        p0, p1, p2, p3 = c[i - 1], c[i], c[i + 1], c[i + 2]
        n = max(2, int(norm(p2 - p1) / step))
        t = np.linspace(0.0, 1.0, n, endpoint=False)[:, None]
        out.append(0.5 * ((2 * p1) + (-p0 + p2) * t + (2 * p0 - 5 * p1 + 4 * p2 - p3) * t**2
                          + (-p0 + 3 * p1 - 3 * p2 + p3) * t**3))
    out.append(c[-2][None])
    return np.vstack(out)
