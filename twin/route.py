"""The route cue: where the planned route goes on, seen from the tip.

A platform with a tracked tip (an electromagnetic sensor or shape sensing, as robotic
bronchoscopy has) and a route planned on a pre-operative scan knows the direction from
the tip to the route a little ahead. In the twin the planned route is the phantom's
centerline from the entry to the episode's target (`Phantom.path_to`), and the tip pose
is the camera's: the cue is the unit vector from the lens to the route's point
`lookahead_mm` beyond the tip's closest point on it, in the camera frame (x right,
y down, z forward). The image axes are the bending axes, so x and y are what a
left/right and an up/down bend would change; z < 0 means the route lies behind.

It is an optional policy input (`--route`), not one of the paper's: the policy's
other inputs are the frame, the instruction, the previous action and, optionally, the
robot's proprioception. Offline it is computed from a session's recorded tip poses
and its phantom (`twin.phantoms.registry.build_phantom`), so any twin session can
train it; a real session has no planned route."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from twin.centerline import Centerline

ROUTE_DIM = 3
ROUTE_LR_INDEX, ROUTE_UD_INDEX = 0, 1     # the camera frame's x (right) and y (down)


@dataclass(frozen=True)
class RouteConfig:
    lookahead_mm: float = 30.0        # how far along the route beyond the tip's closest point


def route_cue(path: Centerline, tip_pos_m: np.ndarray, tip_quat_xyzw: np.ndarray,
              cfg: RouteConfig = RouteConfig()) -> np.ndarray:
    """[..., 3] float32 unit vectors in the camera frame, for tip positions [..., 3] m
    and orientations [..., 4] (x, y, z, w) along `path`."""
    pos = np.asarray(tip_pos_m, dtype=np.float64).reshape(-1, 3)
    rot = Rotation.from_quat(np.asarray(tip_quat_xyzw, dtype=np.float64).reshape(-1, 4)).as_matrix()
    ahead = np.stack([path.point_at(path.project(p)[0] + cfg.lookahead_mm * 1e-3) for p in pos])
    v = np.einsum("nji,nj->ni", rot, ahead - pos)           # world -> camera: R^T (q - p)
    v /= np.linalg.norm(v, axis=1, keepdims=True) + 1e-12
    return v.astype(np.float32).reshape(np.shape(tip_pos_m)[:-1] + (ROUTE_DIM,))
