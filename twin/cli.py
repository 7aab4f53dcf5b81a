"""The twin's subcommands: `snapshot`, `expert` (a demonstrator run) and `bench twin`. Each is a
`main(args)` a test can call; the loops live in library modules."""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from twin.calibration import default_config
from twin.config import REALTIME_RENDER, RenderMode
from twin.demonstrator import DemonstratorConfig
from twin.episode import run_demonstrator_episode
from twin.errors import TwinError
from twin.outside_view import OutsideView, side_by_side
from twin.sim import Twin, make_twin
from twin.tasks import Mode


def add_phantom_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--phantom", default="colon", help="colon, colon-wide, lung or stomach (default colon)")
    p.add_argument("--phantom-seed", type=int, default=0, help="seed of the procedural phantom")
    p.add_argument("--mesh", help="your own lumen mesh (OBJ/STL/PLY) instead of a procedural phantom")
    p.add_argument("--centerline", help="centerline file for --mesh (CSV x,y,z[,r] or JSON)")
    p.add_argument("--units", default="mm", choices=["mm", "m"], help="units of --mesh and --centerline")


def render_mode_args(p: argparse.ArgumentParser, realtime: bool = False) -> None:
    """`realtime`: the commands that run on the wall clock (handoff, teleop) default to
    `REALTIME_RENDER`; record, replay and evaluation keep PyBullet's synchronous frames,
    which every recording and the shipped checkpoint's training data were made with."""
    default = REALTIME_RENDER if realtime else RenderMode()
    p.add_argument("--pipelined", action=argparse.BooleanOptionalAction, default=bool(default.frame_latency_steps),
                   help="render each frame in a process of its own while the physics computes the next step: "
                        "frames one control step late (recorded per step as frame_latency_steps), replay still "
                        "exact; default %(default)s")
    p.add_argument("--renderer", default=default.renderer, choices=["pybullet", "gl"],
                   help="the tip camera's rasteriser: PyBullet's EGL plugin (every recording so far) or OpenGL "
                        "directly (the same frames to a few hundredths of a grey level, 3-4 times faster; see "
                        "docs/twin.md); default %(default)s")


def render_mode(args) -> RenderMode:
    return RenderMode(frame_latency_steps=int(args.pipelined), renderer=args.renderer)


def retraction_args(p: argparse.ArgumentParser) -> None:
    """The demonstrator's urgent retraction, selectable so each change to it is measured."""
    p.add_argument("--retract-min-speed", type=float, default=DemonstratorConfig.retract_min_speed,
                   help="the demonstrator's urgent retraction: share of full speed it keeps with the tip bent "
                        "far, straightening (default %(default)s; the earlier demonstrator slowed to 0.3)")
    p.add_argument("--straighten-max-deg", type=float, default=DemonstratorConfig.straighten_max_deg,
                   help="the demonstrator's urgent retraction: most bend it releases or re-centres per step and "
                        "axis, degrees (default %(default)s; 2.5 before, a tie with the pull)")


def retraction_config(args, **kw) -> DemonstratorConfig:
    """The demonstrator with the urgent retraction `retraction_args` chose."""
    return DemonstratorConfig(retract_min_speed=args.retract_min_speed,
                              straighten_max_deg=args.straighten_max_deg, **kw)


def _twin(args, render: bool = True, mode: RenderMode = RenderMode()) -> Twin:
    if args.mesh and not args.centerline:
        raise TwinError("--mesh needs --centerline (the lumen's centerline file)")
    return make_twin(args.phantom, mesh=args.mesh, centerline=args.centerline, units=args.units,
                     render=render, phantom_seed=args.phantom_seed,
                     config=mode.applied(default_config()))


def _caption(twin: Twin, obs, mode: Mode, status) -> list[str]:
    return [f"{twin.phantom.name}  t={obs.time_s:5.2f}s  step {obs.step}  mode {mode.value}  "
            f"path {status.path_s_mm:5.0f}/{twin.paths[twin.target].length * 1e3:.0f} mm",
            f"M1..M4 {' '.join(f'{m:7.0f}' for m in obs.motors)}  bend ud/lr {obs.bend_deg[0]:5.1f}/"
            f"{obs.bend_deg[1]:5.1f} deg  contact {obs.contact_force_n:4.2f} N"]


# -- snapshot ------------------------------------------------------------------------------
def snapshot_main(args) -> int:
    """Drive the demonstrator part of the way in, then save tip view | outside view."""
    with _twin(args) as twin:
        outside = OutsideView(twin.phantom)
        last = {}

        def keep(obs, mode, status):
            last.update(obs=obs, mode=mode, status=status)
            if status.path_s_mm >= args.fraction * twin.paths[twin.target].length * 1e3:
                raise StopIteration

        try:
            run_demonstrator_episode(twin, args.seed, max_steps=args.max_steps, retract=False, on_step=keep)
        except StopIteration:
            pass
        obs = twin.step([0.0, 0.0, 0.0], render=True)    # a still frame where it stopped
        img = side_by_side(obs.rgb, outside.draw(twin.link_positions()),
                           _caption(twin, obs, last["mode"], last["status"]))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img):
        raise TwinError(f"could not write {out}")
    print(out)
    return 0


# -- demonstrator run (`expert`) -------------------------------------------
def expert_main(args) -> int:
    """The demonstrator advances to the target and retracts to the start; writes a video of
    tip view | outside view and a JSON summary."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with _twin(args) as twin:
        outside = OutsideView(twin.phantom)
        video: list[cv2.VideoWriter] = []      # opened with the first frame, at its size
        bar = tqdm(total=args.max_steps, desc=f"demonstrator in {twin.phantom.name}", unit="step", disable=args.quiet)

        sheet: list[np.ndarray] = []

        def record(obs, mode, status):
            bar.update(1)
            if obs.rgb is not None:
                frame = side_by_side(obs.rgb, outside.draw(twin.link_positions()), _caption(twin, obs, mode, status))
                if not video:
                    video.append(cv2.VideoWriter(str(out / "expert.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                                 twin.cfg.physics.control_hz, (frame.shape[1], frame.shape[0])))
                video[0].write(frame)
                if obs.step % args.sheet_every == 0:
                    sheet.append(cv2.resize(frame, (480, 262), interpolation=cv2.INTER_AREA))

        try:
            result = run_demonstrator_episode(twin, args.seed, max_steps=args.max_steps, on_step=record,
                                              render=not args.no_video,
                                              demonstrator_cfg=DemonstratorConfig(steering=args.steering))
        finally:
            bar.total = bar.n          # the episode ends when the demonstrator is back, not at max_steps
            bar.close()
            for v in video:
                v.release()
            if sheet:   # a contact sheet of the run, for readers without a video player
                cols = 3
                sheet += [np.zeros_like(sheet[0])] * (-len(sheet) % cols)
                rows = [np.hstack(sheet[i:i + cols]) for i in range(0, len(sheet), cols)]
                cv2.imwrite(str(out / "expert_sheet.png"), np.vstack(rows))
    summary = {"phantom": twin.phantom.name, "seed": args.seed, **result.to_dict(),
               "video": str(out / "expert.mp4") if not args.no_video else None}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=None if args.json else 2))
    return 0 if result.success else 1


# -- bench twin ----------------------------------------------------------------------------
def bench_twin_main(args) -> int:
    """Control rate with a 480x480 frame per step (synchronous and pipelined), without
    rendering, and the cost of one frame, on a demonstrator-driven episode."""
    def timed(render: bool, latency: int = 0) -> tuple[float, Twin, list[int]]:
        twin = _twin(args, render=render, mode=RenderMode(latency, args.renderer))
        ages = []

        def count(obs, *_):
            ages.append(obs.frame_latency_steps)
        t0 = time.perf_counter()
        run_demonstrator_episode(twin, args.seed, max_steps=args.steps, retract=True, on_step=count, render=render)
        return len(ages) / (time.perf_counter() - t0), twin, ages

    hz_phys, twin, _ = timed(False)
    twin.close()
    hz_pipe, twin, ages = timed(True, latency=1)
    twin.close()
    hz_render, twin, _ = timed(True)
    times = []
    for _ in range(args.frames):
        t0 = time.perf_counter()
        twin.render_frame()
        times.append((time.perf_counter() - t0) * 1e3)
    result = {"phantom": twin.phantom.name, "steps": args.steps,
              "control_hz_render480": round(hz_render, 2), "control_hz_pipelined": round(hz_pipe, 2),
              "frame_latency_steps_pipelined": max(ages), "control_hz_physics": round(hz_phys, 2),
              "render_ms_480": round(statistics.median(times), 2), "renderer": twin.renderer_name,
              "physics_hz": round(1.0 / twin.cfg.physics.dt, 1), "realtime": hz_render >= twin.cfg.physics.control_hz,
              "mesa_threads": os.environ.get("LP_NUM_THREADS", "all cores")}
    twin.close()
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


def register(sub: argparse._SubParsersAction, bench_sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("snapshot", help="tip view beside an outside view of the scope in a phantom (PNG)")
    add_phantom_args(p)
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--seed", type=int, default=0, help="episode seed (start pose, target)")
    p.add_argument("--fraction", type=float, default=0.5, help="how far along the path to stop (0..1)")
    p.add_argument("--max-steps", type=int, default=1500)
    p.set_defaults(func=snapshot_main)

    p = sub.add_parser("expert", help="the demonstrator (scripted driver), headless: advance to the target "
                                      "and retract (video + JSON)")
    add_phantom_args(p)
    p.add_argument("--out", required=True, help="folder for expert.mp4 and summary.json")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=1500)
    p.add_argument("--no-video", action="store_true", help="physics only, no frames")
    p.add_argument("--steering", default="lumen", choices=["lumen", "centerline"],
                   help="the demonstrator's steering (see docs/twin.md)")
    p.add_argument("--sheet-every", type=int, default=60, help="steps between contact-sheet frames")
    p.add_argument("--headless", action="store_true", help="accepted for symmetry; this command never opens a window")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON line")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=expert_main)

    p = bench_sub.add_parser("twin", help="control rate with and without 480x480 rendering, frame cost")
    add_phantom_args(p)
    p.add_argument("--steps", type=int, default=300, help="demonstrator steps per measurement")
    p.add_argument("--frames", type=int, default=30, help="frames for render_ms_480")
    p.add_argument("--renderer", default="pybullet", choices=["pybullet", "gl"], help="the rasteriser to time")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=bench_twin_main)
