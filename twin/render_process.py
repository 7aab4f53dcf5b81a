"""The tip camera in a process of its own, for the pipelined twin.

PyBullet holds the interpreter lock while it steps and while it renders, so in one
process the frame and the physics run one after the other. A second PyBullet world
with the same textured lumen and the same scope (the tip camera can see its own shaft
when it loops ahead), posed from the twin's joint positions for PyBullet's renderer, or
the gl renderer drawing the twin's segment poses as capsules, renders exactly the frame
the twin's own camera would, and it can do so while the twin steps the physics of the
next control step.

    cam = RenderProcess(phantom, camera_config, scope_placement)
    cam.submit(eye, rot, scope)              # returns at once (scope: see submit)
    ...                                      # the physics of the next step runs here
    rgb = cam.collect()                      # [H, W, 3] uint8: the frame of that pose

One request at a time; `collect` waits for it."""

from __future__ import annotations

import multiprocessing as mp
import os
from dataclasses import asdict, dataclass

import numpy as np

from twin.config import CameraConfig, ScopeConfig, TissueConfig
from twin.errors import TwinError
from twin.processes import silence_stdout, stop_serving
from twin.tissue import no_dents


@dataclass(frozen=True)
class ScopePlacement:
    """How the twin built its scope (`twin.scope.build_scope`), to build it again."""

    cfg: ScopeConfig
    base_pos: tuple[float, float, float]        # m, the carriage at rest
    base_quat: tuple[float, float, float, float]
    tube_length_m: float


def _serve(conn, phantom, camera: dict, tissue: TissueConfig, scope: ScopePlacement, use_egl: bool,
           threads: int) -> None:
    mesh = str(phantom.mesh_path)
    texture = str(phantom.texture_path) if phantom.texture_path is not None else None
    cfg = CameraConfig(**camera)
    gl = cfg.renderer == "gl"
    # Mesa reads its rasteriser thread count when the context is made: set it first
    os.environ.setdefault("LP_NUM_THREADS", str(threads))
    silence_stdout()
    import cv2
    # the shading's OpenCV kernels on one thread: split over two they cost the frame about
    # 9 % more CPU for 0.6 ms less wall time, and where frames are many (`record`) both
    # cores are busy already; the frames are the same bit for bit
    cv2.setNumThreads(1)
    from twin.camera import TipCamera
    from twin.quiet import c_output_silenced, pybullet as pb
    from twin.gl_renderer import GLScene
    from twin.scope import build_scope, segment_capsules

    with c_output_silenced():
        c = pb.connect(pb.DIRECT)
        if not gl:          # PyBullet draws this world: the plugin and the lumen first, as in the twin
            cam = TipCamera(c, cfg, GLScene(mesh, texture, ()), tissue, use_egl=use_egl)
        tube, layout = build_scope(c, scope.cfg, np.asarray(scope.base_pos), np.asarray(scope.base_quat),
                                   scope.tube_length_m)
        if gl:
            cam = TipCamera(c, cfg, GLScene(mesh, texture, segment_capsules(scope.cfg, layout), phantom), tissue)
        pb.resetBasePositionAndOrientation(tube, scope.base_pos, scope.base_quat, physicsClientId=c)
        joints = range(pb.getNumJoints(tube, physicsClientId=c))
        # past the EGL renderer's first frames, as the twin's own camera is (TipCamera.warm_up):
        # from here on both draw the same frame of the same pose, bit for bit
        cam.warm_up(np.asarray(scope.base_pos, dtype=float), np.eye(3))
    conn.send(cam.renderer_name)
    while (request := conn.recv()) is not None:
        eye, rot, scope_pose, dents, motion_t_s = request
        if not gl:
            for j in joints:
                pb.resetJointState(tube, j, scope_pose[j], physicsClientId=c)
        rgb = cam.render(eye, rot, scope_pose if gl else (), dents, motion_t_s)[0]
        conn.send_bytes(np.ascontiguousarray(rgb).reshape(-1).data)    # flat: a byte count, not a row count
    cam.close()


class RenderProcess:
    def __init__(self, phantom, camera: CameraConfig, scope: ScopePlacement, use_egl: bool = True,
                 threads: int = 2, start_timeout_s: float = 60.0, tissue: TissueConfig = TissueConfig()):
        """`phantom`: a `twin.phantoms.Phantom` (its visual mesh and texture); `threads`:
        Mesa's rasteriser threads in the render process (two: with one a frame takes
        about 1.5 times as long, and the render process is the pipeline's slow stage)."""
        ctx = mp.get_context("spawn")       # no fork after PyBullet and EGL have started threads
        self._conn, child = ctx.Pipe()
        self.busy = False
        self._proc = ctx.Process(target=_serve, name="twin-render", daemon=True,
                                 args=(child, phantom, asdict(camera), tissue, scope, use_egl, threads))
        self._proc.start()
        child.close()
        if not self._conn.poll(start_timeout_s):
            self.close()
            raise TwinError(f"the render process did not start in {start_timeout_s:.0f} s")
        try:
            self.renderer_name = self._conn.recv()
        except EOFError:
            self.close()
            raise TwinError(f"the render process exited while starting (code {self._proc.exitcode})") from None
        self._frame = np.empty((camera.height_px, camera.width_px, 3), np.uint8)

    def submit(self, eye: np.ndarray, rot: np.ndarray, scope_pose: np.ndarray, dents=None, motion_t_s: float = 0.0
               ) -> None:
        """Camera position [3] m and axes [3, 3]; the scope: its joint positions (Bullet
        order) for PyBullet's renderer, which poses a copy of it, its segments' poses [S, 7]
        (`twin.scope.segment_poses`) for gl, which draws them as capsules;
        where the wall yields (`twin.tissue`, default none); the wall motion's clock, s."""
        assert not self.busy, "one frame at a time"
        dents = no_dents() if dents is None else np.asarray(dents, np.float64)
        self._conn.send((np.asarray(eye, np.float64), np.asarray(rot, np.float64), np.asarray(scope_pose, np.float64),
                         dents, float(motion_t_s)))
        self.busy = True

    def collect(self) -> np.ndarray:
        """The frame of the last submitted pose (a new array)."""
        assert self.busy, "no frame was asked for"
        try:
            self._conn.recv_bytes_into(self._frame.reshape(-1))
        except EOFError:
            raise TwinError(f"the render process died (exit code {self._proc.exitcode})") from None
        finally:
            self.busy = False
        return self._frame.copy()

    def close(self) -> None:
        if self.busy and self._proc.is_alive():
            try:
                self.collect()
            except TwinError:
                pass
        stop_serving(self._proc, self._conn)
