"""`Twin`: the scope in a phantom, stepped at the 20 Hz control rate.

    twin = Twin("colon")
    obs = twin.reset(seed=3)
    obs = twin.step([-40, 0, 10])        # advance 2 mm, bend right 0.2 deg

Data flows one way: action -> motors -> physics -> observation. The action is a
motor-unit increment `[a_fwd, a_ud, a_lr]` per control step; a_fwd < 0 advances.

Pipelined (`CameraConfig.frame_latency_steps = 1`): the frame of each step is rendered
in a process of its own (`twin.render_process`) while the physics of the next step runs,
so a step returns the frame of the step before, its age in `Observation.frame_latency_steps`."""

from __future__ import annotations

import dataclasses
import math
import uuid
import weakref

import numpy as np
from twin.quiet import c_output_silenced, pybullet as pb

from twin.camera import TipCamera
from twin.calibration import default_config
from twin.config import TwinConfig, scope_length_mm
from twin.errors import ActionError, TwinError
from twin.phantoms import Phantom, build_phantom, load_custom
from twin import scope as scope_mod
from twin.gl_renderer import GLScene
from twin.lumen_view import LumenSighting, LumenView
from twin.state import Observation, TwinState, bullet_file, drop_state
from twin.motion import RigidPieces, WallMotion
from twin.tissue import LumenMesh, no_dents, tile_files


class Twin:
    def __init__(self, phantom: Phantom | str = "colon", config: TwinConfig | None = None, *,
                 render: bool = True, phantom_seed: int = 0, phantom_params: dict | None = None,
                 use_egl: bool = True):
        self.cfg = config or default_config()     # the nominal twin, or the one calibrated to a robot
        self.phantom = phantom if isinstance(phantom, Phantom) else build_phantom(phantom, phantom_seed, phantom_params)
        self.render_enabled = render
        self.client = None
        self._render_proc = None       # the camera in its own process (`twin.render_process`)
        self._ahead = None             # pipelined: the frame of the current pose, when already at hand
        self._token = uuid.uuid4().hex      # tells this twin's in-process snapshots from others'
        self._wall_motion = None       # the wall's motion (`twin.motion`), when on
        self.motion_t0_s = 0.0         # its phase at step 0, drawn at each reset
        with c_output_silenced():      # PyBullet and Mesa print banners while setting up
            self._build(use_egl)
        # pipelined frames, and the gl renderer always, are drawn in a process of their own:
        # gl's EGL context beside PyBullet's EGL plugin in one process crashes PyBullet's
        # next frame (both share the process's EGL display)
        if render and (self.cfg.camera.frame_latency_steps or self.cfg.camera.renderer == "gl"):
            from twin.render_process import RenderProcess, ScopePlacement

            placement = ScopePlacement(self.cfg.scope, tuple(self.base_pos), tuple(self.base_quat),
                                       self._tube_m)
            try:
                self._render_proc = RenderProcess(self.phantom, self.cfg.camera, placement, use_egl,
                                                  tissue=self.cfg.tissue)
            except Exception:
                self.close()
                raise
        self.reset(seed=0)

    def _build(self, use_egl: bool) -> None:
        c = self.client = pb.connect(pb.DIRECT)
        ph = self.cfg.physics
        pb.setGravity(0, 0, 0, physicsClientId=c)   # the lumen and an overtube carry the tube's weight
        pb.setTimeStep(ph.dt, physicsClientId=c)
        pb.setPhysicsEngineParameter(numSolverIterations=ph.solver_iterations, deterministicOverlappingPairs=1,
                                     physicsClientId=c)
        # the renderer plugin must be loaded before any visual shape exists; the "gl"
        # renderer draws in the render process
        gl = self.cfg.camera.renderer == "gl"
        if self.cfg.tissue.motion.on and self.render_enabled and not gl:
            raise TwinError("wall motion needs the gl renderer (--renderer gl): PyBullet's would reload the whole "
                            "lumen mesh every frame, about 270 ms")
        self.camera = None
        if self.render_enabled and not gl:
            self.camera = TipCamera(c, self.cfg.camera, GLScene(str(self.phantom.mesh_path), self._texture(), ()),
                                    self.cfg.tissue, use_egl=use_egl)
        self.wall = self._load_lumen()
        self._lumen_view = LumenView(c, self.wall_bodies)
        sc = self.cfg.scope
        paths = [self.phantom.path_to(k) for k in range(len(self.phantom.targets))]
        self.start_s = self.phantom.branches[0].centerline.project(self.phantom.start.center)[0]
        reach = scope_length_mm(sc, self.phantom.name) * 1e-3
        scope_mod.check_reach(self.phantom, paths, reach)
        need = max(p.length for p in paths) + 0.06     # slack for a loop in the shaft
        tube = min(reach, need)
        sc = scope_mod.fit_links(sc, tube)          # a long tube: fewer, longer links (one body holds 127)
        self.cfg = dataclasses.replace(self.cfg, scope=sc)
        self.entry = self.phantom.entry_point
        self.axis = self.phantom.entry_direction
        self.base_quat = scope_mod.rotation_to(self.axis)
        # the carriage starts so that the tip face sits at the start region's centre
        self.body, self.layout = scope_mod.build_scope(c, sc, self.entry, self.base_quat, tube)
        self._tube_m = tube
        self.base_pos = self.entry + self.axis * (self.start_s - self.layout.tube_length_m)
        pb.resetBasePositionAndOrientation(self.body, self.base_pos.tolist(), self.base_quat.tolist(),
                                           physicsClientId=c)
        # retraction may bring the tip back to the entry; insertion stops with the carriage
        # at the entry port
        self.depth_range_m = (-(self.start_s - 0.002), self.layout.tube_length_m - self.start_s - 0.004)
        self.paths = paths
        self._inside = [False] * self.layout.n_passive
        lay, sc = self.layout, self.cfg.scope
        self._passive_joints = list(lay.passive_joints)
        self._tip_links = frozenset(lay.segment_links[-(sc.bending_links + 1):])   # bending section + tip
        scope_mod.joint_friction(c, self.body, self._passive_joints, sc)
        self._stiffness = np.full(len(lay.passive_joints), sc.passive_stiffness_nm_per_rad)
        self.motors = np.zeros(4)
        self.step_count = 0
        self.target = 0
        self.clip_count = 0
        if self.camera is not None:          # the whole scene is loaded
            self.camera.warm_up(*self.tip_pose())

    # -- set-up ----------------------------------------------------------------------------
    def _texture(self) -> str | None:
        return str(self.phantom.texture_path) if self.phantom.texture_path is not None else None

    def _load_lumen(self) -> int:
        c, w = self.client, self.cfg.wall
        motion = self.cfg.tissue.motion
        if motion.on:       # the collision wall in rigid pieces, each following the motion (`twin.motion`)
            mesh = LumenMesh(self.phantom.collision_path, motion.collision_tile_mm)
            # from files, as the still wall: a trimesh given as vertex arrays gets a wider
            # collision margin (contacts 1 mm off the wall)
            paths = tile_files(mesh, self.phantom.collision_path, motion.collision_tile_mm)
            shapes = [(np.unique(mesh.faces[t]), pb.createCollisionShape(
                pb.GEOM_MESH, fileName=str(path), flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=c))
                for t, path in zip(mesh.tiles, paths)]
            self._wall_pieces = RigidPieces(mesh.vertices, [used for used, _ in shapes])
            self._wall_motion = WallMotion(self.phantom, mesh.vertices, motion)
        else:
            shapes = [(None, pb.createCollisionShape(pb.GEOM_MESH, fileName=str(self.phantom.collision_path),
                                                     flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=c))]
        # the camera draws the visual mesh (`TipCamera`); PyBullet's renderer would draw a body
        # without a visual shape as its collision mesh, so this one has a speck out of sight
        speck = pb.createVisualShape(pb.GEOM_SPHERE, radius=1e-6, visualFramePosition=[1e3, 1e3, 1e3],
                                     physicsClientId=c)
        bodies = []
        for _, col in shapes:
            body = pb.createMultiBody(0, col, speck, physicsClientId=c)
            # compliant (Kelvin-Voigt) contact: the wall yields F / stiffness under a push F
            pb.changeDynamics(body, -1, contactStiffness=w.stiffness_n_per_m, contactDamping=w.damping_n_s_per_m,
                              lateralFriction=w.friction, physicsClientId=c)
            bodies.append(body)
        self.wall_bodies, self._wall_order = frozenset(bodies), bodies
        return bodies[0]

    # -- motors ------------------------------------------------------------------------------
    # The feeding unit drives the tube through friction rollers: M1 (and its counter-
    # rotating twin M2) count roller rotation, insertion negative like a_fwd. Each step
    # asks the tube for the commanded travel; against more than the slip force it stays
    # behind, so depth and -M1 * mm_per_unit part exactly when the rollers slip, as on
    # the real robot.
    def _achieved_depth_m(self) -> float:
        return pb.getJointState(self.body, self.layout.feeder, physicsClientId=self.client)[0]

    def _bend_rad(self, motors: np.ndarray) -> tuple[float, float]:
        k = math.radians(self.cfg.scope.deg_per_unit)
        return motors[3] * k, motors[2] * k      # (ud from M4, lr from M3)

    def _apply_action(self, action, depth_m: float):
        """Validated, clipped action -> (new motors [4], clipped, executed action [3],
        feeder depth target for the end of the step)."""
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (3,):
            raise ActionError(f"action must have 3 values [a_fwd, a_ud, a_lr], got {a.size}")
        if not np.all(np.isfinite(a)):
            raise ActionError(f"action contains NaN or inf: {a.tolist()}")
        sc = self.cfg.scope
        lim = np.asarray(sc.max_step_units)
        clipped = bool(np.any(np.abs(a) > lim))
        a = np.clip(a, -lim, lim)
        m = self.motors
        # carriage travel: from the entry port back to the start of the phantom
        target = float(np.clip(depth_m - a[0] * sc.mm_per_unit * 1e-3, *self.depth_range_m))
        a_fwd = -(target - depth_m) * 1e3 / sc.mm_per_unit
        ud_lim, lr_lim = sc.bend_limit_ud_deg / sc.deg_per_unit, sc.bend_limit_lr_deg / sc.deg_per_unit
        new = np.array([m[0] + a_fwd, -(m[0] + a_fwd),
                        np.clip(m[2] + a[2], -lr_lim, lr_lim), np.clip(m[3] + a[1], -ud_lim, ud_lim)])
        total = math.hypot(new[2], new[3]) * sc.deg_per_unit
        if total > sc.bend_limit_deg:           # the mechanical stop holds the bend on its circle
            new[2:] *= sc.bend_limit_deg / total
        executed = np.array([a_fwd, new[3] - m[3], new[2] - m[2]])
        clipped |= bool(np.any(np.abs(executed - a) > 1e-6))
        return new, clipped, executed, target

    # -- public API ----------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None) -> Observation:
        """Tip back in the start region. `seed` draws the target (lung: any distal branch)
        and a small random start (depth +-3 mm, bend +-10 deg); `options` may fix
        `target`, `depth_mm`, `bend_deg` = (ud, lr)."""
        opts = dict(options or {})
        rng = np.random.default_rng(seed)
        sc = self.cfg.scope
        target = int(opts.get("target", rng.integers(len(self.phantom.targets))))
        if not 0 <= target < len(self.phantom.targets):
            raise TwinError(f"target {target} does not exist (this phantom has {len(self.phantom.targets)})")
        self.target = target
        depth_mm = float(np.clip(opts.get("depth_mm", rng.uniform(-3.0, 3.0)),
                                 self.depth_range_m[0] * 1e3, self.depth_range_m[1] * 1e3))
        drawn = rng.uniform(-10.0, 10.0, 2)
        most = self.phantom.start_bend_max_deg
        if most is not None and np.hypot(*drawn) > most:       # a narrow entry: the same draw, scaled in
            drawn = drawn * most / np.hypot(*drawn)
        ud, lr = opts.get("bend_deg", drawn)
        ud = float(np.clip(ud, -sc.bend_limit_ud_deg, sc.bend_limit_ud_deg))
        lr = float(np.clip(lr, -sc.bend_limit_lr_deg, sc.bend_limit_lr_deg))
        self.motors = np.array([-depth_mm / sc.mm_per_unit, depth_mm / sc.mm_per_unit,
                                lr / sc.deg_per_unit, ud / sc.deg_per_unit])
        self.step_count = 0
        self.clip_count = 0
        # the wall motion's phase: a draw of its own, so the draws above stay those of a still wall
        self.motion_t0_s = float(opts.get("motion_t0_s", np.random.default_rng(
            None if seed is None else [seed, 36]).uniform(0.0, 60.0)))
        self._pose_wall(self.motion_time(0))
        with c_output_silenced():     # Mesa prints a banner on the first frames after a reset
            self._pose_scope(depth_mm * 1e-3)
            return self._observe(np.zeros(3), False, (0.0, 0.0, 0.0))

    def _pose_scope(self, depth_m: float) -> None:
        """Straight tube at `depth_m`, bending joints at the motors' bend, at rest."""
        c, b, lay = self.client, self.body, self.layout
        for j in range(pb.getNumJoints(b, physicsClientId=c)):
            pb.resetJointState(b, j, 0.0, 0.0, physicsClientId=c)
        pb.resetJointState(b, lay.feeder, depth_m, 0.0, physicsClientId=c)
        u, l = self._bend_rad(self.motors)
        n = len(lay.bend_x)
        for jx, jy in zip(lay.bend_x, lay.bend_y):
            pb.resetJointState(b, jx, u / n, 0.0, physicsClientId=c)
            pb.resetJointState(b, jy, l / n, 0.0, physicsClientId=c)
        self._hold()

    def _hold(self) -> None:
        """Motor commands for standing still at the current motors, guide set from the depth."""
        u, l = self._bend_rad(self.motors)
        scope_mod.drive(self.client, self.body, self.layout, self.cfg.scope, 0.0, u, l)
        self._update_guide(force=True)

    def step(self, action, render: bool | None = None) -> Observation:
        render = self.render_enabled if render is None else render
        proc = self._render_proc
        if proc is not None and self.cfg.camera.frame_latency_steps:
            if not render:
                self._drop_frame()
            elif self._ahead is None and not proc.busy:     # the last step had no frame: ask for it now
                proc.submit(*self.tip_pose(), self._scope_for_frame(), self.dents(),
                            self.motion_time(self.step_count))
        depth0 = self._achieved_depth_m()
        new, clipped, executed, depth1 = self._apply_action(action, depth0)
        self.clip_count += int(clipped)
        c, sc, n_sub = self.client, self.cfg.scope, self.cfg.physics.substeps
        old = self.motors
        speed = (depth1 - depth0) * self.cfg.physics.control_hz
        self._update_guide()
        self._pose_wall(self.motion_time(self.step_count + 1))     # where the wall is at the step's end
        force = tip_force = indent = 0.0
        for k in range(1, n_sub + 1):
            u, l = self._bend_rad(old + (new - old) * (k / n_sub))   # bend drivers ramp over the step
            scope_mod.drive(c, self.body, self.layout, sc, speed, u, l)
            scope_mod.spring_torques(c, self.body, self._passive_joints, self._stiffness)
            pb.stepSimulation(physicsClientId=c)
            for cp in self._wall_contacts():
                force += cp[9]
                indent = max(indent, -cp[8])
                if cp[3] in self._tip_links:
                    tip_force += cp[9]
        self.motors = new
        self.step_count += 1
        return self._observe(executed, clipped, (force / n_sub, tip_force / n_sub, indent), render=render,
                             pipelined=self.cfg.camera.frame_latency_steps == 1)

    def snapshot(self) -> TwinState:
        with bullet_file() as path:
            pb.saveBullet(str(path), physicsClientId=self.client)
            data = path.read_bytes()
        state = TwinState(data, self.motors.copy(), self.step_count, self.target, self.clip_count, self.motion_t0_s)
        sid = pb.saveState(physicsClientId=self.client)
        state.memory = (self._token, sid)
        weakref.finalize(state, drop_state, self.client, sid)
        return state

    def restore(self, state: TwinState) -> Observation:
        if state.memory is not None and state.memory[0] == self._token:
            pb.restoreState(stateId=state.memory[1], physicsClientId=self.client)
        else:
            with bullet_file() as path:
                path.write_bytes(state.bullet)
                pb.restoreState(fileName=str(path), physicsClientId=self.client)
        self.motors = state.motors.copy()
        self.step_count, self.target, self.clip_count = state.step, state.target, state.clip_count
        self.motion_t0_s = state.motion_t0_s          # the wall's pieces came back with the world
        self._hold()
        return self._observe(np.zeros(3), False, (0.0, 0.0, 0.0))

    # -- compact state (robomimic's get_state / reset_to): what a session stores per step
    def state_names(self) -> list[str]:
        """Names of the entries of `get_state()`: every joint's position and velocity
        (Bullet joint order: feeder, tube, bending section), then M1..M4."""
        n = pb.getNumJoints(self.body, physicsClientId=self.client)
        names = [pb.getJointInfo(self.body, j, physicsClientId=self.client)[1].decode() for j in range(n)]
        return [f"q:{x}" for x in names] + [f"qd:{x}" for x in names] + [f"M{k}" for k in range(1, 5)]

    def get_state(self) -> np.ndarray:
        """[2 * joints + 4] float64: joint positions (m, rad), velocities (m/s, rad/s) and
        motor targets (units). The wall is still, or moves with the step and the reset's
        phase (`set_state` poses it), so this is the whole world up to the contact solver's
        warm-start cache, which is empty when the scope rests in the start region (where
        every episode begins)."""
        js = pb.getJointStates(self.body, range(pb.getNumJoints(self.body, physicsClientId=self.client)),
                               physicsClientId=self.client)
        return np.concatenate([[s[0] for s in js], [s[1] for s in js], self.motors])

    def set_state(self, state: np.ndarray, step: int = 0) -> Observation:
        """Put the world into a `get_state()` vector and return its observation."""
        n = pb.getNumJoints(self.body, physicsClientId=self.client)
        v = np.asarray(state, dtype=np.float64).reshape(-1)
        if v.shape != (2 * n + 4,):
            raise TwinError(f"state vector has {v.size} values, this twin needs {2 * n + 4}")
        for j in range(n):
            pb.resetJointState(self.body, j, v[j], v[n + j], physicsClientId=self.client)
        self.motors = v[2 * n:].copy()
        self.step_count = step
        self._pose_wall(self.motion_time(step))
        self._hold()
        return self._observe(np.zeros(3), False, (0.0, 0.0, 0.0))

    def probe_wall(self, force_n: float, seconds: float = 1.0) -> float:
        """Wall indentation in mm under a steady push (`twin.wall_probe`)."""
        from twin.wall_probe import probe_wall

        return probe_wall(self, force_n, seconds)

    def close(self) -> None:
        if self._render_proc is not None:
            self._render_proc.close()
            self._render_proc = None

        if self.client is not None:
            if self.camera is not None:
                self.camera.close()
                self.camera.make_current()
            with c_output_silenced():
                pb.disconnect(physicsClientId=self.client)
            self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- helpers shared by reset, step and restore -----------------------------------------
    def tip_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Camera position [3] and camera axes [3, 3] (columns right, down, forward)."""
        st = pb.getLinkState(self.body, self.layout.tip_link, computeForwardKinematics=True,
                             physicsClientId=self.client)
        rot = np.array(pb.getMatrixFromQuaternion(st[5])).reshape(3, 3)
        # the lens sits at the centre of the rounded distal cap, one radius behind the
        # cap's apex, so a wall indented by less than a radius never covers it
        sc = self.cfg.scope
        pos = np.array(st[4]) + rot[:, 2] * (sc.tip_length_mm * 1e-3 - sc.radius_m)
        return pos, rot

    @property
    def renderer_name(self) -> str | None:
        """"egl" or "tiny" (PyBullet's), "gl", or None without a camera."""
        if self._render_proc is not None:
            return self._render_proc.renderer_name
        return self.camera.renderer_name if self.camera is not None else None

    def render_frame(self) -> np.ndarray:
        """The tip-camera frame of the current pose (what `step` would have returned)."""
        if not self.render_enabled:
            raise TwinError("this twin was built with render=False: it has no camera")
        return self._frame(*self.tip_pose(), pipelined=False)[0]

    def sight_lumen(self, toward: np.ndarray | None = None) -> LumenSighting:
        """Where the tip camera sees the lumen now (`twin.lumen_view`); `toward` (world
        direction) picks among several openings."""
        pos, rot = self.tip_pose()
        rest = self.rest_position(pos)          # the centerline is the still lumen's
        nearest = min((b.centerline for b in self.phantom.branches), key=lambda cl: cl.project(rest)[1])
        return self._lumen_view.sight(pos, rot, nearest.point_at(nearest.project(rest)[0]) + (pos - rest), toward)

    def link_positions(self) -> np.ndarray:
        """Joint-end positions of every tube segment, proximal to distal, plus the tip [N+1, 3]."""
        states = pb.getLinkStates(self.body, list(self.layout.segment_links), computeForwardKinematics=True,
                                  physicsClientId=self.client)
        pts = [np.array(s[4]) for s in states]
        tip, _ = self.tip_pose()
        return np.vstack(pts + [tip])

    def _update_guide(self, force: bool = False) -> None:
        """Segments still proximal of the entry are outside the body, in the feeding
        unit's guide, which holds them straight (stiff joints) so the push reaches the
        part inside; inside, the tube bends freely against the walls. The guide keeps
        the shaft straight up to the entry, so which segments are outside follows from
        the feeder's achieved depth alone."""
        lay, sc = self.layout, self.cfg.scope
        outside_m = lay.tube_length_m - self.start_s - self._achieved_depth_m()
        for i, start in enumerate(lay.passive_start_m):
            inside = bool(start > outside_m)
            if force or inside != self._inside[i]:
                self._inside[i] = inside
                k = sc.passive_stiffness_nm_per_rad if inside else sc.guide_stiffness_nm_per_rad
                self._stiffness[2 * i:2 * i + 2] = k

    def _scope_for_frame(self) -> np.ndarray:
        """What the render process poses the scope from (`RenderProcess.submit`)."""
        if self.cfg.camera.renderer == "gl":
            return scope_mod.segment_poses(self.client, self.body, self.layout)
        return self._joint_positions()

    def _joint_positions(self) -> np.ndarray:
        js = pb.getJointStates(self.body, range(pb.getNumJoints(self.body, physicsClientId=self.client)),
                               physicsClientId=self.client)
        return np.array([s[0] for s in js])

    def dents(self) -> np.ndarray:
        """Where the scope presses into the wall now (`twin.tissue` rows: point on the wall,
        push direction, indentation, m), as the camera draws it; none when the wall is drawn
        rigid (`TissueConfig.visible_dent`)."""
        if not self.cfg.tissue.visible_dent:
            return no_dents()
        # the penetrations of this pose (after a restore as after a step), by a query that leaves
        # the solver's contact cache alone: refreshing the cache would change the next step. A
        # moving wall has hundreds of pieces: there, the contacts of the step's last substep
        points = (pb.getClosestPoints(self.body, self.wall, 0.0, physicsClientId=self.client)
                  if self._wall_motion is None else self._wall_contacts())
        rows = [(*cp[6], *(-np.asarray(cp[7])), -cp[8]) for cp in points if cp[8] < 0]
        return np.asarray(rows, dtype=np.float64).reshape(-1, 7)

    # -- the wall's motion (`twin.motion`) ----------------------------------------------------
    def motion_time(self, step: int) -> float:
        """The wall motion's clock at control step `step`, s."""
        return step / self.cfg.physics.control_hz + self.motion_t0_s

    def _pose_wall(self, t_s: float) -> None:
        """Each rigid piece of the collision wall where the motion carries it at `t_s`."""
        if self._wall_motion is None:
            return
        quats, trans = self._wall_pieces.fit(self._wall_motion.moved(t_s))
        for body, q, t in zip(self._wall_order, quats.tolist(), trans.tolist()):
            pb.resetBasePositionAndOrientation(body, t, q, physicsClientId=self.client)

    def rest_position(self, p: np.ndarray) -> np.ndarray:
        """A point in the lumen, carried back to where it lies in the still lumen (task checks
        and regions are set on the still phantom): the motion of the lumen's centre there."""
        if self._wall_motion is None:
            return np.asarray(p, dtype=np.float64)
        return np.asarray(p, dtype=np.float64) - self._wall_motion.centre_shift(p, self.motion_time(self.step_count))

    def _wall_contacts(self) -> list:
        c = self.client
        if self._wall_motion is None:
            return pb.getContactPoints(self.body, self.wall, physicsClientId=c)
        return [cp for cp in pb.getContactPoints(self.body, physicsClientId=c) if cp[2] in self.wall_bodies]

    def _drop_frame(self) -> None:
        """Forget the pipelined frame in flight or at hand (the pose it shows is gone)."""
        if self._render_proc.busy:
            self._render_proc.collect()
        self._ahead = None

    def _frame(self, pos, rot, pipelined: bool) -> tuple[np.ndarray | None, int]:
        """(frame, its age in steps). Pipelined, a step returns the frame of the pose
        before it and leaves its own pose rendering; otherwise the frame is of `pos`."""
        proc = self._render_proc
        if proc is None:
            if self.camera is None:
                return None, 0
            return self.camera.render(pos, rot, dents=self.dents())[0], 0
        t = self.motion_time(self.step_count)
        if pipelined:
            rgb = self._ahead if self._ahead is not None else proc.collect()
            proc.submit(pos, rot, self._scope_for_frame(), self.dents(), t)
            self._ahead = None
            return rgb, 1
        self._drop_frame()          # reset, restore: the frame of this pose, now, from the same renderer
        proc.submit(pos, rot, self._scope_for_frame(), self.dents(), t)
        self._ahead = proc.collect()
        return self._ahead, 0

    def _observe(self, executed, clipped, contact, render: bool = True, pipelined: bool = False) -> Observation:
        c, lay = self.client, self.layout
        pos, rot = self.tip_pose()
        quat = scope_mod.quat_from_matrix(rot)
        rgb, age = self._frame(pos, rot, pipelined) if render else (None, 0)
        js = pb.getJointStates(self.body, [lay.feeder] + list(lay.bend_x) + list(lay.bend_y), physicsClientId=c)
        n = len(lay.bend_x)
        q = np.array([s[0] for s in js])
        return Observation(
            step=self.step_count, time_s=self.step_count / self.cfg.physics.control_hz, rgb=rgb,
            tip_pos_m=pos, tip_quat_xyzw=quat, depth_mm=float(q[0] * 1e3),
            bend_deg=np.degrees([q[1:1 + n].sum(), q[1 + n:].sum()]), motors=self.motors.copy(),
            action=np.asarray(executed, dtype=np.float64), clipped=clipped,
            contact_force_n=float(contact[0]), tip_contact_force_n=float(contact[1]),
            wall_indent_mm=float(contact[2] * 1e3), target=self.target, frame_latency_steps=age,
            tip_rest_m=self.rest_position(pos))


def make_twin(phantom: str, *, mesh: str | None = None, centerline: str | None = None, units: str = "mm",
              **kw) -> Twin:
    """A twin on a named phantom, or on a user's mesh + centerline when `mesh` is given."""
    if mesh is not None:
        return Twin(load_custom(mesh, centerline, units=units), **kw)
    return Twin(phantom, **kw)
