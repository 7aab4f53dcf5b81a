"""Physiological motion of the lumen wall: a displacement field u(x, t) of the rest wall
(`MotionConfig`), the same for the mesh the camera draws and the one the scope collides with.

- breathing: every wall point moves along the entry axis (the trachea's: the diaphragm pulls
  the tree that way) by `breathing_amplitude_mm` times its path length from the entry over
  the longest one (the periphery moves most, the trachea hardly), and the calibre grows by
  `breathing_dilation`, both times w(t) = (1 - cos 2 pi f t) / 2 (0: end of expiration, the
  rest mesh; 1: full inspiration).
- peristalsis: contraction rings travelling from the entry along the main path, the radius
  shrinking by `wave_contraction` at a crest, g = ((1 + cos phi) / 2)^4 with
  phi = 2 pi (f t - s / wavelength); in a stomach only over the antrum (the last
  `antrum_fraction` of the path to the pylorus), growing towards it; side branches stay still.

Each wall point is described once by the nearest centerline sample: its centre, its
offset from it (the calibre direction), its arc length on the main path and its path
length from the entry through the branch tree."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from twin.config import MotionConfig

BREATHING, PERISTALSIS, ALL = "breathing", "peristalsis", "all"


def _tree_samples(phantom, step_m: float = 5e-4):
    """Centerline samples of every branch: points [N, 3], path length from the entry [N],
    arc length on the main path (NaN off it) [N]."""
    offsets = {}
    for k, b in enumerate(phantom.branches):     # a parent is listed before its children
        if b.parent is None:
            offsets[k] = 0.0
        else:
            s_join, _ = phantom.branches[b.parent].centerline.project(b.centerline.points[0])
            offsets[k] = offsets[b.parent] + s_join
    main = phantom.path_to(0)
    pts, dist, along = [], [], []
    for k, b in enumerate(phantom.branches):
        cl = b.centerline
        s = np.arange(0.0, cl.length, step_m)
        p = np.array([cl.point_at(x) for x in s])
        pts.append(p)
        dist.append(offsets[k] + s)
        on_main = [main.project(q) for q in p]
        along.append(np.array([sm if d < 1e-4 else np.nan for sm, d in on_main]))
    return np.vstack(pts), np.concatenate(dist), np.concatenate(along), main.length


class WallMotion:
    """u(x, t) for the points `rest` [V, 3] (m) of `phantom`'s wall under `cfg`."""

    def __init__(self, phantom, rest: np.ndarray, cfg: MotionConfig):
        self.cfg = cfg
        self._lung = phantom.name.startswith("lung")
        self.rest = np.asarray(rest, dtype=np.float64)
        pts, dist, along, main_len = _tree_samples(phantom)
        self._samples, self._sample_reach = cKDTree(pts), dist / dist.max()
        _, idx = self._samples.query(self.rest)
        self._radial = self.rest - pts[idx]                   # from the centerline to the wall
        self._reach = self._sample_reach[idx]                 # 0 at the entry, 1 at the farthest branch end
        axis = phantom.entry_direction
        self._axis = axis / np.linalg.norm(axis)
        # the waves run along the main path: its wall points' arc length on it (side branches stay still)
        s = along[idx]
        self._along = np.nan_to_num(s, nan=0.0)
        gain = np.ones(len(s))
        if phantom.name.startswith("stomach"):                # antral waves only, growing to the pylorus
            start = (1.0 - cfg.antrum_fraction) * main_len
            gain = np.clip((self._along - start) / (main_len - start), 0.0, 1.0)
        self._wave_gain = np.where(np.isnan(s), 0.0, gain)

    @property
    def breathing(self) -> bool:
        """"all" is each phantom's own motion: a lung breathes, a gut contracts."""
        return self.cfg.kind == BREATHING or (self.cfg.kind == ALL and self._lung)

    @property
    def peristalsis(self) -> bool:
        return self.cfg.kind == PERISTALSIS or (self.cfg.kind == ALL and not self._lung)

    def inspiration(self, t_s: float) -> float:
        """w(t) in [0, 1]: 0 at the end of expiration (the rest mesh)."""
        return 0.5 * (1.0 - math.cos(2.0 * math.pi * self.cfg.breaths_per_min / 60.0 * t_s))

    def displacement(self, t_s: float) -> np.ndarray:
        """u [V, 3] in metres at time `t_s` (s)."""
        c = self.cfg
        u = np.zeros_like(self.rest)
        if self.breathing:
            w = self.inspiration(t_s)
            u += w * (c.breathing_amplitude_mm * 1e-3 * self._reach[:, None] * self._axis
                      + c.breathing_dilation * self._radial)
        if self.peristalsis:
            phi = 2.0 * math.pi * (c.waves_per_min / 60.0 * t_s - self._along / (c.wave_length_mm * 1e-3))
            g = ((1.0 + np.cos(phi)) / 2.0) ** 4
            u -= (c.wave_contraction * g * self._wave_gain)[:, None] * self._radial
        return u

    def moved(self, t_s: float) -> np.ndarray:
        return self.rest + self.displacement(t_s)

    def centre_motion(self, p_rest: np.ndarray, t_s: float) -> np.ndarray:
        """How far the lumen's centre at the still lumen's point `p_rest` has moved at `t_s`
        [3], m: breathing carries it along the axis; contraction waves close the wall round it."""
        if not self.breathing:
            return np.zeros(3)
        reach = self._sample_reach[self._samples.query(np.asarray(p_rest))[1]]
        return self.inspiration(t_s) * self.cfg.breathing_amplitude_mm * 1e-3 * reach * self._axis

    def centre_shift(self, p: np.ndarray, t_s: float) -> np.ndarray:
        """`centre_motion` for a point `p` of the moving lumen (looked up where it was)."""
        shift = np.zeros(3)
        for _ in range(2):
            shift = self.centre_motion(np.asarray(p) - shift, t_s)
        return shift


class RigidPieces:
    """Pieces of a mesh (each the points `groups[k]` of `rest` [V, 3]), and the rotation and
    translation that carry each closest to where a displacement field moves its points
    (least squares, Kabsch, all pieces at once): how a wall in rigid pieces follows the field."""

    def __init__(self, rest: np.ndarray, groups: list[np.ndarray]):
        self._idx = np.concatenate(groups)
        self._seg = np.repeat(np.arange(len(groups)), [len(g) for g in groups])
        self._n = np.bincount(self._seg).astype(np.float64)[:, None]
        self._x = rest[self._idx]
        self._cx = self._mean(self._x)
        self._xc = self._x - self._cx[self._seg]

    def _mean(self, p: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(self._seg, weights=p[:, d]) for d in range(3)], 1) / self._n

    def fit(self, moved: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(quaternions xyzw [G, 4], translations [G, 3]) of the pieces under `moved` [V, 3]."""
        y = moved[self._idx]
        cy = self._mean(y)
        yc = y - cy[self._seg]
        h = np.stack([np.bincount(self._seg, weights=self._xc[:, i] * yc[:, j]) for i in range(3) for j in range(3)],
                     1).reshape(-1, 3, 3)
        u, _, vt = np.linalg.svd(h)
        v, ut = np.swapaxes(vt, 1, 2), np.swapaxes(u, 1, 2)
        d = np.sign(np.linalg.det(v @ ut))
        r = v @ (np.eye(3) * np.stack([np.ones_like(d), np.ones_like(d), d], 1)[:, None, :]) @ ut
        t = cy - np.einsum("gij,gj->gi", r, self._cx)
        return Rotation.from_matrix(r).as_quat(), t
