"""The tip camera's rasteriser on OpenGL directly (moderngl on a headless EGL context),
for `CameraConfig.renderer = "gl"`.

PyBullet's EGL plugin spends most of a frame on work that does not depend on the
scene (about 25 ms of wall time and 50 ms of CPU for a 64x64 frame of one box on this
machine) and cannot be told not to. This draws the same textured lumen with the same
view and projection matrices into a frame-sized framebuffer and reads back albedo and
window-space depth, the two things `TipCamera.shade` needs: about 5 ms a frame. Texture
rows run bottom-up and mipmaps are filtered trilinearly, as PyBullet's renderer does, so
the albedo matches it to a mean of 0.06 grey levels and the depth to 1e-5.

It runs only in the render process (`twin.render_process`): its EGL context beside
PyBullet's EGL plugin in one process crashes PyBullet's next frame (they share the
process's EGL display, and the plugin relies on its own context staying current).

The scope is drawn as a dark sheath of capsules, one per tube segment, at the segments'
poses; PyBullet draws its own, slightly fatter convex hulls of them in debug colours
(their silhouettes overlap by about 0.56 IoU in a view along the shaft). The tip camera
sees the shaft only where it loops ahead."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from twin.tissue import LumenMesh

SHEATH_RGB = (38, 38, 42)       # a black endoscope sheath under the tip light

_VS = """#version 330
uniform mat4 view; uniform mat4 proj; uniform mat4 model;
in vec3 in_pos; in vec2 in_uv; out vec2 uv;
void main() { uv = in_uv; gl_Position = proj * view * model * vec4(in_pos, 1.0); }"""
_FS_TEXTURE = """#version 330
uniform sampler2D tex; in vec2 uv; out vec4 color;
void main() { color = texture(tex, uv); }"""
_FS_FLAT = """#version 330
uniform vec3 rgb; in vec2 uv; out vec4 color;
void main() { color = vec4(rgb, 1.0); }"""


def capsule_mesh(radius: float, length: float, sides: int = 16, rings: int = 4) -> np.ndarray:
    """Triangle corners [3T, 3] of a capsule spanning z in [0, length] (hemispherical ends)."""
    profile = [(radius * math.sin(a), radius - radius * math.cos(a)) for a in np.linspace(0, math.pi / 2, rings + 1)]
    profile += [(radius * math.cos(a), length - radius + radius * math.sin(a))
                for a in np.linspace(0, math.pi / 2, rings + 1)]
    ang = np.linspace(0, 2 * math.pi, sides + 1)
    tris = []
    for (r0, z0), (r1, z1) in zip(profile, profile[1:]):
        for a0, a1 in zip(ang, ang[1:]):
            p = [(r0 * math.cos(a0), r0 * math.sin(a0), z0), (r0 * math.cos(a1), r0 * math.sin(a1), z0),
                 (r1 * math.cos(a1), r1 * math.sin(a1), z1), (r1 * math.cos(a0), r1 * math.sin(a0), z1)]
            tris += [p[0], p[1], p[2], p[0], p[2], p[3]]
    return np.asarray(tris, np.float32)


def _pose_matrix(pos, quat_xyzw) -> np.ndarray:
    """Column-major 4x4 of a pose, as OpenGL takes it."""
    x, y, z, w = quat_xyzw
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, pos
    return m.T.astype(np.float32)


def _in_front(view, poses: np.ndarray, reach: np.ndarray) -> np.ndarray:
    """Indices of the capsules not wholly behind the camera: the shaft behind the tip is
    most of them, and their draw calls were a tenth of a frame's CPU. `reach`: [S, 2] each
    capsule's centre along its axis and its bounding sphere's radius, m."""
    if not len(poses):
        return np.zeros(0, np.int64)
    x, y, z, w = poses[:, 3:].T
    axis = np.stack([2 * (x * z + y * w), 2 * (y * z - x * w), 1 - 2 * (x * x + y * y)], 1)
    centre = poses[:, :3] + axis * reach[:, :1]
    row = np.asarray(view, np.float64)[[2, 6, 10, 14]]      # eye-space z (the camera looks along -z)
    return np.flatnonzero(-(centre @ row[:3] + row[3]) > -reach[:, 1])


@dataclass(frozen=True)
class GLScene:
    mesh: str                                   # the lumen's visual OBJ (with texture coordinates)
    texture: str | None                         # its PNG
    capsules: tuple[tuple[float, float], ...]   # (radius, length) m of each scope segment, in pose order
    phantom: object = None                      # its `twin.phantoms.Phantom`: the centerlines a wall motion follows


class GLRenderer:
    def __init__(self, scene: GLScene, width: int, height: int):
        import moderngl

        mesh, texture, capsules = scene.mesh, scene.texture, scene.capsules
        ctx = self.ctx = moderngl.create_standalone_context(backend="egl")
        self.size = (width, height)
        self._textured = ctx.program(vertex_shader=_VS, fragment_shader=_FS_TEXTURE)
        self._flat = ctx.program(vertex_shader=_VS, fragment_shader=_FS_FLAT)
        self.mesh = LumenMesh(mesh)
        pos, uv = self.mesh.corners()
        self._positions = ctx.buffer(pos.tobytes())      # rewritten while the wall is dented
        self._rest = True
        self._lumen = ctx.vertex_array(self._textured, [(self._positions, "3f", "in_pos"),
                                                        (ctx.buffer(uv.tobytes()), "2f", "in_uv")])
        img = np.full((1, 1, 3), 255, np.uint8) if texture is None else cv2.imread(str(texture))[..., ::-1]
        self._tex = ctx.texture((img.shape[1], img.shape[0]), 3, np.ascontiguousarray(img[::-1]).tobytes())
        self._tex.build_mipmaps()
        self._tex.filter = (moderngl.LINEAR_MIPMAP_LINEAR, moderngl.LINEAR)
        self._capsules = []
        for shape in sorted(set(capsules)):
            corners = capsule_mesh(*shape)
            vao = ctx.vertex_array(self._flat, [(ctx.buffer(corners.tobytes()), "3f", "in_pos")])
            self._capsules.append((shape, vao))
        self._shape_of = [dict(self._capsules)[s] for s in capsules]
        self._reach = np.array([(length / 2, length / 2 + radius) for radius, length in capsules]).reshape(-1, 2)
        self._fbo = ctx.framebuffer(color_attachments=[ctx.renderbuffer(self.size)],
                                    depth_attachment=ctx.depth_renderbuffer(self.size))
        self._identity = np.eye(4, dtype=np.float32).tobytes()
        self._flat["rgb"].value = tuple(c / 255 for c in SHEATH_RGB)

    def render(self, view, proj, poses=(), dents=(), dent_radius_m: float = 0.0, vertices=None
               ) -> tuple[np.ndarray, np.ndarray]:
        """`view`, `proj`: PyBullet's column-major matrices (16 floats each); `poses`:
        [S, 7] position and quaternion xyzw of each capsule; `dents`: where the wall yields
        (`twin.tissue`); `vertices`: the mesh's vertices where a moving wall has them (default
        at rest). Returns albedo [H, W, 3] uint8 and window-space depth [H, W] float32 (1
        where nothing was drawn), top row first."""
        import moderngl

        ctx, w, h = self.ctx, *self.size
        still = vertices is None and not len(dents)
        if not (still and self._rest):
            moved = self.mesh.dented(np.asarray(dents).reshape(-1, 7), dent_radius_m, vertices)[0]
            self._positions.write(self.mesh.corners(moved)[0].tobytes())
            self._rest = still
        self._fbo.use()
        ctx.enable(moderngl.DEPTH_TEST)
        self._fbo.clear(0.7, 0.7, 0.8, 1.0, depth=1.0)
        for prog in (self._textured, self._flat):
            prog["view"].write(np.asarray(view, np.float32).tobytes())
            prog["proj"].write(np.asarray(proj, np.float32).tobytes())
        self._textured["model"].write(self._identity)
        self._tex.use(0)
        self._lumen.render()
        # the lens sits inside the tip's own capsule: its faces are seen from behind and,
        # as in PyBullet's renderer, culled (capsule triangles wind outward)
        ctx.enable(moderngl.CULL_FACE)
        for k in _in_front(view, poses, self._reach):
            self._flat["model"].write(_pose_matrix(poses[k, :3], poses[k, 3:]).tobytes())
            self._shape_of[k].render()
        ctx.disable(moderngl.CULL_FACE)
        rgb = np.frombuffer(self._fbo.read(components=3), np.uint8).reshape(h, w, 3)[::-1]
        depth = np.frombuffer(self._fbo.read(components=1, attachment=-1, dtype="f4"), np.float32).reshape(h, w)[::-1]
        return rgb, depth
