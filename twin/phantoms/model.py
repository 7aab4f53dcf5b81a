"""The phantom as the rest of the twin sees it: a lumen mesh plus its centerlines,
a start region and target regions. Geometry in metres."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twin.centerline import Centerline
from twin.vector import norm

COLLISION_MESH = "lumen_collision.obj"   # beside the visual mesh: the same walls, open at the entry


@dataclass(frozen=True)
class Region:
    """A sphere the tip must enter (start or target)."""

    name: str
    center: np.ndarray   # [3] m
    radius: float        # m

    def contains(self, p: np.ndarray) -> bool:
        return float(norm(np.asarray(p) - self.center)) <= self.radius


@dataclass(frozen=True)
class Branch:
    name: str
    centerline: Centerline
    parent: int | None      # index of the parent branch; None for the root


@dataclass(frozen=True)
class Phantom:
    name: str
    mesh_path: Path               # watertight OBJ (with texture coordinates)
    texture_path: Path | None     # PNG mucosa texture for the OBJ's UVs
    branches: tuple[Branch, ...]
    start: Region
    targets: tuple[Region, ...]
    target_branches: tuple[int, ...]   # branch whose distal end each target sits on
    seed: int = 0
    params: dict = field(default_factory=dict)
    # the largest bend a seeded reset may draw (deg, total): a narrow user lumen has no room
    # for the default +-10 deg per axis at the entry; None: the default
    start_bend_max_deg: float | None = None

    @property
    def collision_path(self) -> Path:
        """The lumen mesh open at the entry (same walls, no cap behind the entry)."""
        return self.mesh_path.with_name(COLLISION_MESH)

    @property
    def entry_point(self) -> np.ndarray:
        return self.branches[0].centerline.points[0]

    @property
    def entry_direction(self) -> np.ndarray:
        return self.branches[0].centerline.tangent_at(0.0, span=0.01)

    def path_to(self, target: int) -> Centerline:
        """Centerline from the entry to target `target`, through the branch tree."""
        chain, b = [], self.target_branches[target]
        while b is not None:
            chain.append(b)
            b = self.branches[b].parent
        chain.reverse()
        path = self.branches[chain[0]].centerline
        for child in chain[1:]:
            cl = self.branches[child].centerline
            s_join, _ = path.project(cl.points[0])
            path = path.truncated(0.0, s_join).concat(cl)
        return path

    # -- persistence (the mesh cache) ------------------------------------------------
    def to_json(self) -> dict:
        return {
            "name": self.name, "seed": self.seed, "params": self.params,
            "mesh": self.mesh_path.name,
            "texture": self.texture_path.name if self.texture_path else None,
            "branches": [{"name": b.name, "parent": b.parent,
                          "points_m": b.centerline.points.tolist(),
                          "radius_m": b.centerline.radius.tolist()} for b in self.branches],
            "start": _region_json(self.start),
            "targets": [_region_json(t) for t in self.targets],
            "target_branches": list(self.target_branches),
            "start_bend_max_deg": self.start_bend_max_deg,
        }

    @classmethod
    def from_json(cls, d: dict, folder: Path) -> "Phantom":
        return cls(
            name=d["name"], mesh_path=folder / d["mesh"],
            texture_path=(folder / d["texture"]) if d.get("texture") else None,
            branches=tuple(Branch(b["name"], Centerline(np.array(b["points_m"]), np.array(b["radius_m"])),
                                  b["parent"]) for b in d["branches"]),
            start=_region_from(d["start"]),
            targets=tuple(_region_from(t) for t in d["targets"]),
            target_branches=tuple(d["target_branches"]),
            seed=d.get("seed", 0), params=d.get("params", {}), start_bend_max_deg=d.get("start_bend_max_deg"),
        )

    def save(self, folder: Path) -> None:
        (folder / "phantom.json").write_text(json.dumps(self.to_json()))


def _region_json(r: Region) -> dict:
    return {"name": r.name, "center_m": np.asarray(r.center).tolist(), "radius_m": r.radius}


def _region_from(d: dict) -> Region:
    return Region(d["name"], np.array(d["center_m"], dtype=np.float64), float(d["radius_m"]))
