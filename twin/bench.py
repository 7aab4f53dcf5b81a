"""`bench twin`: the control rate with a 480x480 frame every step (synchronous and
pipelined), without frames, and the cost of one frame, on a demonstrator-driven episode;
and a frame's cost with the tip pressed on the wall, the wall drawn rigid and yielding
(`TissueConfig.visible_dent`). The twin layer's benchmark; `teleop.bench` and
`endolift.bench` hold the others."""

from __future__ import annotations

import os
import statistics
import time

from twin.calibration import default_config
from twin.config import RenderMode
from twin.episode import run_demonstrator_episode
from twin.phantoms.custom import LumenFiles
from twin.quiet import pybullet as pb
from twin.sim import Twin
from twin.wall_probe import press_tip


def bench_twin(phantom: str = "colon", *, lumen: LumenFiles | None = None, phantom_seed: int = 0, steps: int = 300,
               frames: int = 30, renderer: str = "pybullet", seed: int = 0, motion: str = "none",
               scope_length_mm: float | None = None) -> dict:
    """`lumen`: a user's lumen instead of the procedural `phantom`; `motion`: also the rates
    with the wall moving (`MotionConfig.kind`), beside those of the still wall;
    `scope_length_mm`: the scope's working length (None: the lumen kind's)."""
    where = lumen.load() if lumen else phantom

    def twin(render: bool, latency: int = 0, dent: bool = False, moving: str = "none"):
        mode = RenderMode(latency, renderer, dent, moving, scope_length_mm)
        return Twin(where, mode.applied(default_config()), render=render, phantom_seed=phantom_seed)

    def frame_ms(tw) -> float:
        times = []
        for _ in range(frames):
            t0 = time.perf_counter()
            tw.render_frame()
            times.append((time.perf_counter() - t0) * 1e3)
        return round(statistics.median(times), 2)

    def timed(tw, render: bool) -> tuple[float, list[int]]:
        ages = []
        t0 = time.perf_counter()
        run_demonstrator_episode(tw, seed, max_steps=steps, on_step=lambda obs, *_: ages.append(obs.frame_latency_steps),
                                 render=render)
        return len(ages) / (time.perf_counter() - t0), ages

    with twin(False) as tw:
        hz_phys, _ = timed(tw, False)
    with twin(True, latency=1) as tw:
        hz_pipe, ages = timed(tw, True)
    moving = {}
    if motion != "none":
        with twin(True, moving=motion) as tw:
            moving["control_hz_render480_motion"] = round(timed(tw, True)[0], 2)
        with twin(True, latency=1, moving=motion) as tw:
            moving["control_hz_pipelined_motion"] = round(timed(tw, True)[0], 2)
        with twin(False, moving=motion) as tw:
            moving["control_hz_physics_motion"] = round(timed(tw, False)[0], 2)
            moving["motion"], moving["wall_pieces"] = motion, len(tw.wall_bodies)
    with twin(True, dent=True) as tw:     # the tip pressed on the wall
        force = press_tip(tw, seed, max_steps=300).tip_contact_force_n
        pressed_yielding, contacts = frame_ms(tw), len(tw.dents())
    with twin(True) as tw:
        press_tip(tw, seed, max_steps=300)
        pressed_rigid = frame_ms(tw)
        hz_render, _ = timed(tw, True)
        return {"phantom": tw.phantom.name, "steps": steps, "tube_mm": round(tw.layout.tube_length_m * 1e3),
                "links": pb.getNumJoints(tw.body, physicsClientId=tw.client),
                "passive_link_mm": tw.cfg.scope.passive_link_length_mm,
                "control_hz_render480": round(hz_render, 2), "control_hz_pipelined": round(hz_pipe, 2),
                "frame_latency_steps_pipelined": max(ages), "control_hz_physics": round(hz_phys, 2),
                "render_ms_480": frame_ms(tw), "renderer": tw.renderer_name,
                "pressed_tip_force_n": round(force, 2), "pressed_contacts": contacts,
                "render_ms_480_pressed_rigid": pressed_rigid, "render_ms_480_pressed_yielding": pressed_yielding,
                "physics_hz": round(1.0 / tw.cfg.physics.dt, 1), "realtime": hz_render >= tw.cfg.physics.control_hz,
                "mesa_threads": os.environ.get("LP_NUM_THREADS", "all cores"), **moving}
