"""Where the tip camera sees the lumen: a fan of rays cast from the lens through the
camera's field of view against the phantom wall (PyBullet's batch ray test, about a
millisecond), reduced to the direction of the open, far part of the view.

This is what an endoscopist steers by: the dark opening the light does not reach. It
is computed from geometry, not from the rendered picture, so it costs the same with the
renderer off; it is the demonstrator's steering reference, and a training label that
the policy never receives as an input."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import label
from twin.quiet import pybullet as pb
from twin.scope import STATIC



@dataclass(frozen=True)
class LumenViewConfig:
    rays: int = 15                      # rays per side of the square fan
    half_angle_deg: float = 55.0        # fan half-width about the optical axis (the camera's is 60)
    range_mm: float = 400.0             # a ray that hits nothing within this is open (the far plane)
    open_fraction: float = 0.6          # rays at least this fraction of the deepest count as the opening
    visible_mm: float = 25.0            # deepest ray shorter than this: the lens faces a wall, no lumen in view
    route_power: float = 1.0            # how strongly `toward` picks among the openings


@dataclass(frozen=True)
class LumenSighting:
    error_deg: np.ndarray        # [2] (up, right): angle from the optical axis to the opening
    direction: np.ndarray        # [3] world unit vector towards the opening
    depth_mm: float              # how far the deepest ray reaches
    visible: bool                # an opening is in view (not a wall close-up, lens inside the lumen)


def _fan(cfg: LumenViewConfig) -> np.ndarray:
    """[N, 3] unit ray directions in the camera frame (x right, y down, z forward)."""
    u = np.tan(np.radians(np.linspace(-cfg.half_angle_deg, cfg.half_angle_deg, cfg.rays)))
    x, y = np.meshgrid(u, u)
    d = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


class LumenView:
    def __init__(self, client: int, wall: frozenset[int], cfg: LumenViewConfig | None = None):
        """`wall`: the bodies of the wall (one, or a moving wall's pieces)."""
        self.client, self.wall = client, wall
        self.cfg = cfg or LumenViewConfig()
        self.fan = _fan(self.cfg)

    def sight(self, lens: np.ndarray, rot: np.ndarray, centre: np.ndarray,
              toward: np.ndarray | None = None) -> LumenSighting:
        """lens [3] m, rot [3, 3] camera axes in world; `centre` a point on the lumen's
        centerline near the tip (to tell a lens inside the lumen from one pushed into
        the wall, where every ray would escape). `toward` (a world direction, the route)
        prefers, among the open parts of the view, those that lead that way: where the
        view holds more than one opening (a bifurcation, the wide stomach), the route
        chooses; the steering still goes to what the camera shows."""
        cfg = self.cfg
        reach = cfg.range_mm * 1e-3
        dirs = self.fan @ rot.T
        ends = lens + dirs * reach
        # rays see static bodies only (Bullet's static filter group: the wall), not the scope
        hits = pb.rayTestBatch([lens.tolist()] * len(dirs), ends.tolist(), collisionFilterMask=STATIC,
                               physicsClientId=self.client)
        depth = np.array([h[2] for h in hits]) * reach * 1e3
        # from the lumen's centre towards the lens: the wall in between means the lens was
        # pushed through it, and every ray would escape
        inside = pb.rayTest(centre.tolist(), lens.tolist(), collisionFilterMask=STATIC,
                            physicsClientId=self.client)[0][0] not in self.wall
        dmax = float(depth.max())
        open_ = depth >= cfg.open_fraction * dmax
        if toward is not None:
            cos = self.fan @ (rot.T @ (toward / np.linalg.norm(toward)))
            # separate openings (a bifurcation seen from before the carina): the one the
            # route leads into, not a blend of both, which would aim at the carina
            parts, n = label(open_.reshape(cfg.rays, cfg.rays))
            if n > 1:
                parts = parts.ravel()
                best = max(range(1, n + 1), key=lambda k: float(cos[parts == k].max()))
                open_ &= parts == best
        w = (depth / dmax) ** 4 * open_
        if toward is not None:
            w = w * ((1.0 + cos) / 2.0) ** cfg.route_power
        v = (self.fan * w[:, None]).sum(axis=0)
        error = np.array([math.degrees(math.atan2(-v[1], v[2])), math.degrees(math.atan2(v[0], v[2]))])
        direction = rot @ (v / (np.linalg.norm(v) + 1e-12))
        return LumenSighting(error, direction, dmax, inside and dmax >= cfg.visible_mm)
