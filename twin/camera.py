"""Tip camera: 480x480 RGB with a point light at the lens.

Route to the frame (the fastest honest one found on a 2-core CPU machine): PyBullet's
EGL renderer (Mesa llvmpipe, no segmentation mask) rasterises the textured lumen and
the depth buffer. The lumen mesh carries constant +z vertex normals and the renderer's
directional light points along +z, so the rasteriser returns unshaded albedo. The
endoscope's own light is then computed per pixel from the depth buffer alone
(`TipCamera.shade`): irradiance power * cos(theta) / r^2 plus ambient, a soft sensor
knee, a wet-mucosa highlight, then gamma. Where EGL is missing, TinyRenderer gives the
same albedo."""

from __future__ import annotations

import importlib.util
import math
import os

import cv2
import numpy as np
from twin.quiet import pybullet as pb

from twin.config import CameraConfig, TissueConfig
from twin.errors import TwinError
from twin.tissue import in_view, no_dents

REFERENCE_WIDTH_PX = 480      # pixel-sized settings (the depth smoothing) are given at this width
_egl_pid: int | None = None   # the process that loaded the EGL plugin (a forked child inherits it)


class TipCamera:
    def __init__(self, client: int, cfg: CameraConfig, scene, tissue: TissueConfig = TissueConfig(),
                 use_egl: bool = True):
        """`scene` (`twin.gl_renderer.GLScene`): the lumen (both renderers) and the scope's
        capsules (the "gl" renderer; the "pybullet" one draws the scope's bodies in the
        client's world, and the lumen there in tiles, `twin.lumen_tiles`)."""
        self.client = client
        self.cfg = cfg
        self.renderer = pb.ER_TINY_RENDERER
        self._gl = None
        self._egl = None
        self._tiles = None
        self._dent_radius_m = tissue.dent_radius_mm * 1e-3
        self._motion = None
        if cfg.renderer == "gl":
            from twin.gl_renderer import GLRenderer

            self._gl = GLRenderer(scene, cfg.width_px, cfg.height_px)
            if tissue.motion.on:
                from twin.motion import WallMotion

                self._motion = WallMotion(scene.phantom, self._gl.mesh.vertices, tissue.motion)
        elif use_egl:
            global _egl_pid
            if _egl_pid is not None and _egl_pid != os.getpid():
                # Mesa's EGL does not survive a fork: the child's first frame would wait forever
                raise TwinError("the tip camera's EGL renderer was started in the parent of this forked process; "
                                "start worker processes with 'spawn' (e.g. AsyncVectorEnv(..., context='spawn'))")
            _egl_pid = os.getpid()
            spec = importlib.util.find_spec("eglRenderer")
            plugin = -1 if spec is None else pb.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=client)
            if plugin >= 0:
                from twin.egl_context import PluginContext

                self.renderer = pb.ER_BULLET_HARDWARE_OPENGL
                self._egl = PluginContext()      # made current again before each frame (twin.egl_context)
        if self._gl is None:                     # after the plugin: it draws only what is loaded after it
            from twin.lumen_tiles import TiledLumen

            self._tiles = TiledLumen(client, scene.mesh, scene.texture, tissue.tile_mm)
        w, h = cfg.width_px, cfg.height_px
        self.proj = pb.computeProjectionMatrixFOV(cfg.fov_deg, w / h, cfg.near_mm * 1e-3, cfg.far_mm * 1e-3)
        self.focal_px = 0.5 * h / math.tan(math.radians(cfg.fov_deg) / 2)
        self._corner_rad = math.atan(math.hypot(w, h) / 2 / self.focal_px)    # the view cone, to the corners
        j, i = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        self._rx = (j + 0.5 - w / 2) / self.focal_px        # ray direction per unit depth
        self._ry = (i + 0.5 - h / 2) / self.focal_px
        self._q = 1.0 + self._rx**2 + self._ry**2            # |ray|^2 per unit depth
        self._maps = self._distortion_maps() if cfg.distortion_k1 else None

    def warm_up(self, eye: np.ndarray, rot: np.ndarray) -> None:
        """Draw and discard the first frames of PyBullet's EGL renderer, once its scene is
        loaded: the first two of a new context come out up to 31 grey levels apart from every
        later frame of the same pose (lung, stomach), so without this a frame depended on how
        many the twin had drawn before it."""
        if self._egl is not None:
            for _ in range(2):
                self.render(eye, rot)

    def close(self) -> None:
        if self._tiles is not None:
            self._tiles.close()

    def make_current(self) -> None:
        """This camera's EGL context current, as the plugin's next call expects (a frame, or
        the client's disconnect, which deletes its GL objects)."""
        if self._egl is not None:
            self._egl.make_current()

    @property
    def renderer_name(self) -> str:
        if self._gl is not None:
            return "gl"
        return "egl" if self.renderer == pb.ER_BULLET_HARDWARE_OPENGL else "tiny"

    def _distortion_maps(self):
        """Barrel distortion r_d = r_u (1 + k1 r_u^2), inverted per output pixel."""
        w, h = self.cfg.width_px, self.cfg.height_px
        j, i = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        x, y = (j - w / 2) / (w / 2), (i - h / 2) / (h / 2)
        rd = np.sqrt(x * x + y * y)
        ru = rd.copy()
        for _ in range(8):   # Newton on r_u (1 + k1 r_u^2) = r_d
            k = self.cfg.distortion_k1
            ru -= (ru * (1 + k * ru * ru) - rd) / (1 + 3 * k * ru * ru)
        scale = np.where(rd > 1e-6, ru / np.maximum(rd, 1e-6), 1.0)
        return ((x * scale) * (w / 2) + w / 2).astype(np.float32), ((y * scale) * (h / 2) + h / 2).astype(np.float32)

    def render(self, eye: np.ndarray, rot: np.ndarray, scope_poses=(), dents=None,
               motion_t_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """eye [3] m; rot [3,3] camera axes in world (columns: right, down, forward);
        `scope_poses`: the scope segments' (position, quaternion) for the "gl" renderer;
        `dents`: where the wall yields (`twin.tissue`; default none); `motion_t_s`: the wall
        motion's clock (`twin.motion`; gl only).
        Returns RGB uint8 [H, W, 3] and depth along the optical axis [H, W] in metres
        (inf where the ray escapes the lumen)."""
        cfg = self.cfg
        fwd, down = rot[:, 2], rot[:, 1]
        dents = no_dents() if dents is None else in_view(np.asarray(dents).reshape(-1, 7), self._dent_radius_m, eye,
                                                         fwd, self._corner_rad, cfg.far_mm * 1e-3)
        view = pb.computeViewMatrix(eye.tolist(), (eye + fwd).tolist(), (-down).tolist())
        if self._gl is not None:
            moved = None if self._motion is None else self._motion.moved(motion_t_s)
            albedo, zbuf = self._gl.render(view, self.proj, scope_poses, dents, self._dent_radius_m, moved)
        else:
            self.make_current()
            with self._tiles.dented(dents, self._dent_radius_m):
                _, _, rgba, zbuf, _ = pb.getCameraImage(
                    cfg.width_px, cfg.height_px, view, self.proj, renderer=self.renderer,
                    flags=pb.ER_NO_SEGMENTATION_MASK, lightDirection=[0, 0, 1], shadow=0,
                    # TinyRenderer honours these (pure albedo); the EGL renderer ignores them
                    lightAmbientCoeff=1.0, lightDiffuseCoeff=0.0, lightSpecularCoeff=0.0,
                    physicsClientId=self.client)
            albedo = np.asarray(rgba, dtype=np.uint8).reshape(cfg.height_px, cfg.width_px, 4)[..., :3]
            zbuf = np.asarray(zbuf, dtype=np.float32).reshape(cfg.height_px, cfg.width_px)
        near, far = cfg.near_mm * 1e-3, cfg.far_mm * 1e-3
        z = far * near / (far - (far - near) * zbuf)
        miss = zbuf >= 0.99999
        rgb = self.shade(albedo, z, miss)
        z = np.where(miss, np.inf, z)
        if self._maps is not None:
            rgb = cv2.remap(rgb, *self._maps, cv2.INTER_LINEAR, borderValue=0)
            z = cv2.remap(z, *self._maps, cv2.INTER_NEAREST, borderValue=np.inf)
        return rgb, z

    def shade(self, albedo: np.ndarray, z: np.ndarray, miss: np.ndarray) -> np.ndarray:
        """Point light at the lens, from the depth map alone.

        With P = z (u, v, 1) for normalised image coordinates (u, v), the surface normal
        is n ~ (-z_u, -z_v, z/f + u z_u + v z_v) (z_u, z_v: per-pixel depth derivatives)
        and n . P = z^2 / f, so cos(theta) = z / (f |n| sqrt(1 + u^2 + v^2)). Float32
        and OpenCV kernels throughout: this runs every control step."""
        cfg = self.cfg
        z = z.astype(np.float32, copy=False)
        # depth smoothed over a few pixels first: the wall shades smoothly instead of
        # showing the mesh's facets when the tip is close
        zs = cv2.GaussianBlur(z, (0, 0), cfg.normal_smoothing_px * cfg.width_px / REFERENCE_WIDTH_PX)
        zu = cv2.Sobel(zs, cv2.CV_32F, 1, 0, ksize=1, scale=0.5)
        zv = cv2.Sobel(zs, cv2.CV_32F, 0, 1, ksize=1, scale=0.5)
        w = z * np.float32(1.0 / self.focal_px) + zu * self._rx + zv * self._ry
        cos = z / (np.float32(self.focal_px) * cv2.sqrt((zu * zu + zv * zv + w * w) * self._q) + 1e-20)
        np.minimum(cos, 1.0, out=cos)
        falloff = np.float32(cfg.light_power) / (z * z * self._q)
        irradiance = falloff * cos + np.float32(cfg.ambient)
        # the sensor's soft knee compresses near-wall glare but keeps the hue
        irradiance = (1.0 - cv2.exp(irradiance * np.float32(-cfg.exposure))) * np.float32(1.0 / (1.0 - np.exp(-cfg.exposure)))
        # The texture is display-referred (sRGB), so lighting it and re-encoding is
        # albedo * E^(1/gamma) exactly; the wet-mucosa highlight is added on top. Both
        # are quantised to 8 bits, like the output, for OpenCV's saturating uint8 maths.
        gain = cv2.convertScaleAbs(cv2.pow(irradiance, 1.0 / cfg.gamma), alpha=255.0)
        highlight = cv2.convertScaleAbs(np.minimum(falloff, 1.0) * cv2.pow(cos, cfg.shininess),
                                        alpha=255.0 * cfg.specular)
        gain[miss] = 0
        highlight[miss] = 0
        lit = cv2.multiply(albedo, cv2.merge([gain, gain, gain]), scale=1.0 / 255.0)
        return cv2.add(lit, cv2.merge([highlight, highlight, highlight]))

