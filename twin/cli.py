"""The twin layer's flag groups (a phantom or a user's lumen, the render mode, the
demonstrator's urgent retraction), used by every layer's commands, and its subcommands:
`snapshot`, `demonstrator` (`expert` is its old name) and `bench twin`. Each is a
`main(args)` a test can call; the loops live in library modules, imported when a command
runs, so building the parser (`endolift-twin --help`) loads no simulator."""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from twin.config import CENTERLINE, LUMEN, DemonstratorConfig, RenderMode
from twin.errors import TwinError


@dataclass(frozen=True)
class Command:
    """A subcommand: its name and one-line help, and `flags(parser)`, which adds its flags
    and `func` only when the command is the one asked for, so each layer's heavy modules
    load with its own commands (and `endolift-twin --help` loads none)."""

    name: str
    help: str
    flags: Callable[[argparse.ArgumentParser], None]
    aliases: tuple[str, ...] = ()


PHANTOMS_HELP = "colon, colon-wide, lung or stomach (default colon)"


# -- flag groups ---------------------------------------------------------------------------
def phantom_args(p: argparse.ArgumentParser, lumen: bool = True) -> None:
    """`--phantom`, `--phantom-seed`; with `lumen` also a user's `--mesh` and `--centerline`."""
    p.add_argument("--phantom", default="colon", help=PHANTOMS_HELP)
    p.add_argument("--phantom-seed", type=int, default=0, help="seed of the procedural phantom")
    if lumen:
        p.add_argument("--mesh", help="your own lumen mesh (OBJ/STL/PLY) instead of a procedural phantom")
        p.add_argument("--centerline", help="centerline file for --mesh (CSV x,y,z[,r] or JSON)")
        p.add_argument("--units", default="mm", choices=["mm", "m"], help="units of --mesh and --centerline")


def lumen_files(args):
    """The user's lumen the `phantom_args` flags name (`twin.phantoms.LumenFiles`), or None."""
    if not args.mesh:
        return None
    if not args.centerline:
        raise TwinError("--mesh needs --centerline (the lumen's centerline file)")
    from twin.phantoms.custom import LumenFiles

    return LumenFiles(args.mesh, args.centerline, args.units)


def render_mode_args(p: argparse.ArgumentParser, default: RenderMode = RenderMode()) -> None:
    """`default`: the commands that run on the wall clock (handoff, teleop) take
    `REALTIME_RENDER`, `record` `RECORD_RENDER`; the others PyBullet's synchronous frames,
    which the shipped checkpoints' training data and closed-loop figures were made with."""
    p.add_argument("--pipelined", action=argparse.BooleanOptionalAction, default=bool(default.frame_latency_steps),
                   help="render each frame in a process of its own while the physics computes the next step: "
                        "frames one control step late (recorded per step as frame_latency_steps), replay still "
                        "exact; default %(default)s")
    p.add_argument("--renderer", default=None, choices=["pybullet", "gl"],
                   help="the tip camera's rasteriser: PyBullet's EGL plugin (the recordings in recordings/) or OpenGL "
                        "directly (the same frames to a few hundredths of a grey level, 3-4 times faster; see "
                        f"docs/twin.md); default {default.renderer}, gl with --motion or --yielding-wall")
    p.set_defaults(default_renderer=default.renderer)
    p.add_argument("--yielding-wall", action="store_true",
                   help="draw the wall yielding where the scope presses it, by the contact's indentation "
                        "(docs/twin.md#walls; the physics is the same either way)")
    p.add_argument("--motion", default="none", choices=["none", "breathing", "peristalsis", "all"],
                   help="physiological motion of the wall: breathing, contraction waves along the colon or the "
                        "gastric antrum, or all: each phantom's own (drawn by the gl renderer; docs/twin.md#walls)")
    p.add_argument("--scope-length-mm", type=float, default=None,
                   help="the scope's working length: how far along the lumen the tip can reach (default the "
                        "phantom kind's scope: colon 1330, stomach 1030, lung 600, a user's lumen 1330; "
                        "docs/twin.md#scope); a target beyond it is refused")


def render_mode(args) -> RenderMode:
    """The flags' render mode; a wall that moves or yields takes the gl renderer unless one
    is named (`with_wall`; PyBullet's, named, is refused for a moving wall with the reason)."""
    wall = args.motion != "none" or args.yielding_wall
    renderer = args.renderer or ("gl" if wall else args.default_renderer)
    if args.scope_length_mm is not None and args.scope_length_mm <= 0:
        raise TwinError(f"--scope-length-mm must be positive, got {args.scope_length_mm:g}")
    return RenderMode(frame_latency_steps=int(args.pipelined), renderer=renderer,
                      visible_dent=args.yielding_wall, motion=args.motion, scope_length_mm=args.scope_length_mm)


def demonstrator_args(p: argparse.ArgumentParser, steering: bool = True) -> None:
    """The demonstrator's steering and its urgent retraction, selectable so each change to
    it is measured."""
    if steering:
        p.add_argument("--steering", default=LUMEN, choices=[LUMEN, CENTERLINE],
                       help="the demonstrator's steering: towards the opening the camera shows (default), or the "
                            "first demonstrator's centerline look-ahead point (docs/twin.md)")
    p.add_argument("--retract-min-speed", type=float, default=DemonstratorConfig.retract_min_speed,
                   help="the demonstrator's urgent retraction: share of full speed it keeps with the tip bent "
                        "far, straightening (default %(default)s; the earlier demonstrator slowed to 0.3)")
    p.add_argument("--straighten-max-deg", type=float, default=DemonstratorConfig.straighten_max_deg,
                   help="the demonstrator's urgent retraction: most bend it releases or re-centres per step and "
                        "axis, degrees (default %(default)s; 2.5 before, a tie with the pull)")


def demonstrator_config(args) -> DemonstratorConfig:
    """The demonstrator `demonstrator_args` chose."""
    return DemonstratorConfig(steering=getattr(args, "steering", LUMEN), retract_min_speed=args.retract_min_speed,
                              straighten_max_deg=args.straighten_max_deg)


def output_args(p: argparse.ArgumentParser, json_help: str = "print the result as one JSON line") -> None:
    p.add_argument("--json", action="store_true", help=json_help)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


# -- commands ------------------------------------------------------------------------------
def _twin(args, render: bool = True):
    from twin.calibration import default_config
    from twin.sim import Twin

    lumen = lumen_files(args)
    return Twin(lumen.load() if lumen else args.phantom, render_mode(args).applied(default_config()), render=render,
                phantom_seed=args.phantom_seed)


def _caption(twin, obs, mode, status) -> list[str]:
    return [f"{twin.phantom.name}  t={obs.time_s:5.2f}s  step {obs.step}  mode {mode.value}  "
            f"path {status.path_s_mm:5.0f}/{twin.paths[twin.target].length * 1e3:.0f} mm",
            f"M1..M4 {' '.join(f'{m:7.0f}' for m in obs.motors)}  bend ud/lr {obs.bend_deg[0]:5.1f}/"
            f"{obs.bend_deg[1]:5.1f} deg  contact {obs.contact_force_n:4.2f} N"]


def snapshot_main(args) -> int:
    """Drive the demonstrator part of the way in, then save tip view | outside view."""
    import cv2

    from twin.episode import run_demonstrator_episode
    from twin.outside_view import OutsideView, side_by_side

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


def demonstrator_main(args) -> int:
    """The demonstrator advances to the target and retracts to the start; writes a video of
    tip view | outside view, a contact sheet and a JSON summary."""
    import cv2
    import numpy as np
    from tqdm import tqdm

    from twin.episode import run_demonstrator_episode
    from twin.outside_view import OutsideView, side_by_side

    out = Path(args.out)
    with _twin(args) as twin:         # a lumen the scope cannot drive is refused before anything is written
        out.mkdir(parents=True, exist_ok=True)
        outside = OutsideView(twin.phantom)
        video: list = []      # opened with the first frame, at its size
        bar = tqdm(total=args.max_steps, desc=f"demonstrator in {twin.phantom.name}", unit="step", disable=args.quiet)
        sheet: list = []

        def record(obs, mode, status):
            bar.update(1)
            if obs.rgb is not None:
                frame = side_by_side(obs.rgb, outside.draw(twin.link_positions()), _caption(twin, obs, mode, status))
                if not video:
                    video.append(cv2.VideoWriter(str(out / "demonstrator.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                                                 twin.cfg.physics.control_hz, (frame.shape[1], frame.shape[0])))
                video[0].write(frame)
                if obs.step % args.sheet_every == 0:
                    sheet.append(cv2.resize(frame, (480, 262), interpolation=cv2.INTER_AREA))

        try:
            result = run_demonstrator_episode(twin, args.seed, max_steps=args.max_steps, on_step=record,
                                              render=not args.no_video, demonstrator_cfg=demonstrator_config(args))
        finally:
            bar.total = bar.n          # the episode ends when the demonstrator is back, not at max_steps
            bar.close()
            for v in video:
                v.release()
            if sheet:   # a contact sheet of the run, for readers without a video player
                cols = 3
                sheet += [np.zeros_like(sheet[0])] * (-len(sheet) % cols)
                rows = [np.hstack(sheet[i:i + cols]) for i in range(0, len(sheet), cols)]
                cv2.imwrite(str(out / "demonstrator_sheet.png"), np.vstack(rows))
    summary = {"phantom": twin.phantom.name, "seed": args.seed, "motion": twin.cfg.tissue.motion.kind,
               "yielding_wall": twin.cfg.tissue.visible_dent, **result.to_dict(),
               "video": str(out / "demonstrator.mp4") if not args.no_video else None}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=None if args.json else 2))
    return 0 if result.success else 1


def bench_twin_main(args) -> int:
    from twin.bench import bench_twin

    result = bench_twin(args.phantom, lumen=lumen_files(args), phantom_seed=args.phantom_seed, steps=args.steps,
                        frames=args.frames, renderer=args.renderer, seed=args.seed, motion=args.motion,
                        scope_length_mm=args.scope_length_mm)
    print(json.dumps(result) if args.json else json.dumps(result, indent=2))
    return 0


def _snapshot_flags(p: argparse.ArgumentParser) -> None:
    phantom_args(p)
    p.add_argument("--out", required=True, help="PNG file to write")
    p.add_argument("--seed", type=int, default=0, help="episode seed (start pose, target)")
    p.add_argument("--fraction", type=float, default=0.5, help="how far along the path to stop (0..1)")
    p.add_argument("--max-steps", type=int, default=1500)
    render_mode_args(p)
    p.set_defaults(func=snapshot_main)


def _demonstrator_flags(p: argparse.ArgumentParser) -> None:
    phantom_args(p)
    p.add_argument("--out", required=True, help="folder for demonstrator.mp4, demonstrator_sheet.png and summary.json")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=1500)
    p.add_argument("--no-video", action="store_true", help="physics only, no frames")
    demonstrator_args(p)
    p.add_argument("--sheet-every", type=int, default=60, help="steps between contact-sheet frames")
    render_mode_args(p)
    p.add_argument("--headless", action="store_true", help="accepted for symmetry; this command never opens a window")
    output_args(p, "print the summary as one JSON line")
    p.set_defaults(func=demonstrator_main)


def _bench_twin_flags(p: argparse.ArgumentParser) -> None:
    phantom_args(p)
    p.add_argument("--steps", type=int, default=300, help="demonstrator steps per measurement")
    p.add_argument("--frames", type=int, default=30, help="frames for render_ms_480")
    p.add_argument("--renderer", default="pybullet", choices=["pybullet", "gl"], help="the rasteriser to time")
    p.add_argument("--motion", default="none", choices=["none", "breathing", "peristalsis", "all"],
                   help="also time the twin with its wall moving (needs --renderer gl)")
    p.add_argument("--scope-length-mm", type=float, default=None,
                   help="the scope's working length (default the lumen kind's; a 1.5 m lumen needs more)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=bench_twin_main)


COMMANDS = [
    Command("snapshot", "tip view beside an outside view of the scope in a phantom (PNG)", _snapshot_flags),
    Command("demonstrator", "the demonstrator (the scripted driver that knows the centerline), headless: advance "
                            "to the target and retract (video + JSON); 'expert' is its old name",
            _demonstrator_flags, aliases=("expert",)),
]
BENCHES = [Command("twin", "control rate with and without 480x480 rendering, frame cost", _bench_twin_flags)]
