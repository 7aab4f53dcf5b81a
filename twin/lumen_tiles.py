"""The lumen as PyBullet's renderer draws it when its wall may dent: one visual body per
tile of the mesh (`twin.tissue.LumenMesh`). PyBullet cannot change a loaded mesh, and its
EGL plugin draws no mesh given as vertex arrays, so for one frame each dented tile is
moved out of sight and a displaced copy, loaded from an OBJ file of its own, drawn in
its place; after the frame the copies go and the tiles return. Between frames the world
holds exactly the bodies it was built with (a saved state restores only into the same
bodies). A 300-triangle tile costs about 5 ms to write and load; the whole colon mesh,
26,000 triangles, about 270 ms (2-core AMD EPYC, 2026-12-24), which is why only dented
tiles are redrawn."""

from __future__ import annotations

import hashlib
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np
from twin.quiet import pybullet as pb

from twin.tissue import LumenMesh, tile_files

_AWAY = (1.0e3, 1.0e3, 1.0e3)      # m: past any far plane
_ORIGIN, _IDENTITY = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)


class TiledLumen:
    def __init__(self, client: int, mesh_path: Path, texture_path: Path | None, tile_mm: float = 16.0):
        self.client = client
        self.mesh = LumenMesh(mesh_path, tile_mm)
        self._tex = pb.loadTexture(str(texture_path), physicsClientId=client) if texture_path is not None else None
        self.bodies = [self._load(path) for path in tile_files(self.mesh, mesh_path, tile_mm)]
        self._scratch = Path(tempfile.mkdtemp(prefix="endolift-dents-"))
        # a copy loaded after the first frame takes the wrong texture from changeVisualShape
        # (the EGL plugin passes the public texture id where its renderer wants its own;
        # bullet3 PR #4805), so copies name the texture in a material of their own instead,
        # beside them (the OBJ loader resolves the texture relative to the OBJ)
        self._material = None
        if texture_path is not None:
            self._material = "lumen.mtl"
            (self._scratch / "texture.png").symlink_to(Path(texture_path).resolve())
            (self._scratch / self._material).write_text("newmtl lumen\nKa 1 1 1\nKd 1 1 1\nmap_Kd texture.png\n")

    def _load(self, path: Path, textured: bool = True) -> int:
        c = self.client
        vis = pb.createVisualShape(pb.GEOM_MESH, fileName=str(path), rgbaColor=[1, 1, 1, 1], physicsClientId=c)
        body = pb.createMultiBody(0, -1, vis, physicsClientId=c)
        if textured and self._tex is not None:
            pb.changeVisualShape(body, -1, textureUniqueId=self._tex, physicsClientId=c)
        return body

    @contextmanager
    def dented(self, dents: np.ndarray, radius: float):
        """For the frame drawn inside: the wall under `dents` (`twin.tissue`)."""
        vertices, tiles = self.mesh.dented(dents, radius)
        c, copies = self.client, []
        try:
            for k in tiles:
                copies.append(self._load(self._copy(int(k), vertices), textured=False))
                pb.resetBasePositionAndOrientation(self.bodies[k], _AWAY, _IDENTITY, physicsClientId=c)
            yield
        finally:
            for body in copies:
                pb.removeBody(body, physicsClientId=c)
            for k in tiles:
                pb.resetBasePositionAndOrientation(self.bodies[k], _ORIGIN, _IDENTITY, physicsClientId=c)

    def _copy(self, k: int, vertices: np.ndarray) -> Path:
        """Tile `k` displaced, as an OBJ named by its content: PyBullet caches a mesh by file
        name and keeps it (about 0.4 MB a copy), so a press held still loads its copies once,
        and a changed one gets a new name."""
        tmp = self._scratch / "copy.obj"
        self.mesh.write_tile(k, tmp, vertices, self._material)
        path = self._scratch / f"dent_{hashlib.sha1(tmp.read_bytes()).hexdigest()[:16]}.obj"
        if path.is_file():
            tmp.unlink()
        else:
            tmp.replace(path)
        return path

    def close(self) -> None:
        shutil.rmtree(self._scratch, ignore_errors=True)
