"""The teleop layer's flag groups (the recorder, Ray, nice) and its subcommands: `teleop`,
`record`, `replay`, `repair`, `import`, `compare`, `calibrate`, `bench record` and
`bench search` (`twin.cli.Command`). Each is a `main(args)`; the loops live in library
modules, imported when the command runs."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from teleop.errors import SessionError
from teleop.sessions.schema import FRAME_COMPRESSIONS
from twin.config import REALTIME_RENDER, RECORD_RENDER
from twin.cli import PHANTOMS_HELP, Command, demonstrator_args, output_args, phantom_args, render_mode_args
from twin.flags import add_flags

DEVICE_TYPES = ("keyboard", "gamepad", "script")


def _recorder(args):
    from teleop.sessions.writer import RecorderConfig

    return RecorderConfig(frames=not args.no_frames, compression=args.compression)


def teleop_main(args) -> int:
    from teleop.devices.config import GamepadConfig, KeyboardConfig, ScriptConfig
    from teleop.app import TeleopConfig, run_teleop
    from twin.cli import render_mode

    if args.device == "script" and not args.script:
        raise SessionError("--device script needs --script FILE (timed key/axis events)")
    device = {"keyboard": lambda: KeyboardConfig(), "gamepad": lambda: GamepadConfig(),
              "script": lambda: ScriptConfig(path=args.script)}[args.device]()
    result = run_teleop(TeleopConfig(phantom=args.phantom, phantom_seed=args.phantom_seed, seed=args.seed,
                                     device=device, autopilot=args.autopilot,
                                     autopilot_options={"checkpoint": args.checkpoint},
                                     record=args.record,
                                     steps=args.steps, screenshot=args.screenshot, recorder=_recorder(args),
                                     render_mode=render_mode(args)))
    print(json.dumps(result))
    return 0


def record_main(args) -> int:
    from teleop.pacing import lower_priority
    from teleop.recording import RecordConfig, record
    from twin.cli import demonstrator_config, lumen_files, render_mode
    from twin.flags import from_args

    cfg = from_args(RecordConfig, args, phantom=args.phantom, phantom_seed=args.phantom_seed, lumen=lumen_files(args),
                    recorder=_recorder(args), render_mode=render_mode(args), demonstrator=demonstrator_config(args))
    lower_priority(args.nice)
    summary = record(cfg, args.out, progress=not args.quiet, ray_address=args.ray)
    short = {k: summary[k] for k in ("phantom", "files", "steps", "success_rate", "bend_limit_fraction", "sheet")
             if k in summary}
    short["episodes"] = len(summary["episodes"])
    print(json.dumps(short) if args.json else json.dumps(short, indent=2))
    return 0 if summary["success_rate"] == 1.0 else 1


def repair_main(args) -> int:
    from teleop.sessions.repair import repair

    for path in args.files:
        done = repair(path)
        print(f"{path}: {'repaired (open-for-write flag cleared)' if done else 'closed cleanly, nothing to do'}")
    return 0


def replay_main(args) -> int:
    from teleop.real.regression import is_real_session, replay_real
    from teleop.sessions.replay import replay_session

    if is_real_session(args.session):      # a real-robot session: the twin's frames against its own
        result = replay_real(args.session)
        print(json.dumps({"session": args.session, "real": True, "frames": result.frames,
                          "ssim_mean": result.ssim_mean, "ssim_floor": result.floor, "ok": result.ok})
              if args.json else ("ok: " if result.ok else "DRIFT: ") + result.describe())
        if not result.ok and not args.json:
            print(f"error: {result.describe()}", file=sys.stderr)
        return 0 if result.ok else 1
    report = replay_session(args.session, episodes=args.episode, tolerance_mm=args.tolerance,
                            bend_tolerance_deg=args.bend_tolerance, frames=args.frames,
                            frame_tolerance=args.frame_tolerance, progress=not args.quiet)
    d = report.to_dict()
    if args.json:
        print(json.dumps(d))
    else:
        for e in d["episodes"]:
            print(f"episode {e['episode']}: {e['steps']} steps, max tip deviation {e['max_tip_dev_mm']:.6g} mm, "
                  f"max bend deviation {e['max_bend_dev_deg']:.6g} deg" +
                  (f", max frame deviation {e['max_frame_dev']:g}" if e["max_frame_dev"] is not None else ""))
        print("ok: replay matches the recording" if report.ok else f"DRIFT: {d['first_drift']}")
    if not report.ok and not args.json:
        print(f"error: {d['first_drift']}", file=sys.stderr)
    return 0 if report.ok else 1


def import_main(args) -> int:
    from teleop.real.mp4_csv import import_mp4_csv
    from teleop.real.session import write_real

    s = import_mp4_csv(args.mp4, args.csv, phantom=args.phantom or "", start_depth_mm=args.start_depth_mm,
                       start_bend_deg=tuple(args.start_bend_deg), control_hz=args.control_hz, robot=args.robot)
    write_real(args.out, s)
    for note in s.notes:
        print(f"note: {note}", file=sys.stderr)
    print(json.dumps({"session": args.out, "frames": len(s.camera_t), "commands": len(s.command_t),
                      "notes": s.notes}))
    return 0


def _compare_one(path, out, args) -> dict:
    from teleop.real.compare import compare
    from teleop.real.drive import Drive
    from teleop.real.search import SearchConfig
    from teleop.real.session import read_real
    from twin.calibration import active_calibration

    calib = active_calibration()
    drive = Drive(latency_ms=calib["latency_ms"]) if calib else Drive()
    s = read_real(path, frames_in_memory=False)     # a long session's frames are GBs
    for note in s.notes:
        print(f"note: {path}: {note}", file=sys.stderr)
    rep = compare(s, out, args.phantom, drive, None if args.no_search else SearchConfig(), video=not args.no_video,
                  progress=not args.quiet)
    if args.screenshot:
        from teleop.real.browser import screenshot

        rep["screenshot"] = str(screenshot(rep["html"], Path(out) / "compare.png"))
    return rep


def compare_main(args) -> int:
    src = Path(args.session)
    if src.is_dir():
        files = sorted(src.glob("*.h5"))
        if not files:
            raise SessionError(f"{src} holds no .h5 sessions")
        reports = [{"session": f.name, **_compare_one(f, Path(args.out) / f.stem, args)} for f in files]
        keys = ("frames_compared", "ssim_mean", "lumen_center_error_px", "estimated_latency_ms", "axial_scale",
                "bend_scale")
        summary = [{"session": r["session"], **{k: r[k] for k in keys}, "dropped_frames": r["timing"]["dropped_frames"]}
                   for r in reports]
        Path(args.out, "summary.json").write_text(json.dumps(summary, indent=2))
        if args.json:
            print(json.dumps({"sessions": summary}))
        else:
            cols = ("session",) + keys + ("dropped_frames",)
            print("  ".join(cols))
            for row in summary:
                print("  ".join(f"{row[c]:.3g}" if isinstance(row[c], float) else str(row[c]) for c in cols))
        return 0
    rep = _compare_one(src, args.out, args)
    if args.json:
        print(json.dumps(rep))
    else:
        print(f"{rep['frames_compared']} frames: SSIM {rep['ssim_mean']:.3f}, lumen centre error "
              f"{rep['lumen_center_error_px']:.1f} px (median); estimated latency {rep['estimated_latency_ms']} ms, "
              f"axial scale {rep['axial_scale']}, bending scale {rep['bend_scale']}; report {rep['html']}")
    return 0


def calibrate_main(args) -> int:
    from teleop.real.calibrate import calibrate

    calib = calibrate(args.sessions, args.phantom, args.out, progress=not args.quiet)
    short = {k: calib[k] for k in ("mm_per_unit", "deg_per_unit", "latency_ms")}
    print(json.dumps({**short, "file": args.out,
                      "ssim": [(f["ssim_before"], f["ssim_after"]) for f in calib["fitted_on"]]}))
    return 0


def bench_record_main(args) -> int:
    from teleop.bench import bench_record, bench_record_episodes

    if args.episodes:
        print(json.dumps(bench_record_episodes(args.phantom, args.episodes, args.seed)))
    else:
        print(json.dumps(bench_record(args.phantom, args.steps, args.compression)))
    return 0


def bench_search_main(args) -> int:
    from teleop.bench import bench_search

    print(json.dumps(bench_search(args.phantom, args.ticks, args.latency_ms, args.axial_scale, args.bend_scale,
                                  args.seed, args.session)))
    return 0


def recorder_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--no-frames", action="store_true", help="leave the 480x480 frames out (physics only)")
    p.add_argument("--compression", default=FRAME_COMPRESSIONS[0], choices=FRAME_COMPRESSIONS,
                   help="frame compressor (default %(default)s)")


def ray_args(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument("--ray", metavar="ADDRESS|auto",
                   help=f"run the {what} as Ray tasks on the cluster at ADDRESS (auto: the one this machine belongs "
                        "to; the optional extra .[ray]); the output folder must be storage every node sees")


def nice_args(p: argparse.ArgumentParser) -> None:
    from teleop.pacing import BATCH_NICE

    p.add_argument("--nice", type=int, default=BATCH_NICE,
                   help="run this batch job this many Unix nice levels lower, so a teleop window or the hand-off "
                        "demo beside it keeps 20 Hz; alone it runs as fast (0: normal priority; default %(default)s)")


def _teleop_flags(p: argparse.ArgumentParser) -> None:
    phantom_args(p, lumen=False)
    p.add_argument("--device", default="keyboard", choices=DEVICE_TYPES)
    p.add_argument("--script", help="input script for --device script (JSON of timed key/axis/button events)")
    p.add_argument("--autopilot", help="what the hand-off key (P) gives control to: demonstrator, or policy "
                                       "(EndoLIFT, with the trigger supervisor)")
    p.add_argument("--checkpoint", help="--autopilot policy: policy folder (default: the shipped policy's distilled "
                                        "student)")
    p.add_argument("--record", help="session file (.h5) to record into")
    p.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    p.add_argument("--steps", type=int, help="stop after this many control steps")
    p.add_argument("--screenshot", help="save the window as PNG at the end")
    recorder_args(p)
    render_mode_args(p, REALTIME_RENDER)
    p.set_defaults(func=teleop_main)


def _record_flags(p: argparse.ArgumentParser) -> None:
    from teleop.recording import RecordConfig

    phantom_args(p)            # a procedural phantom, or a user's --mesh and --centerline
    p.add_argument("--out", required=True, help="folder for the session files")
    add_flags(p, RecordConfig)
    demonstrator_args(p)
    p.add_argument("--headless", action="store_true", help="accepted for symmetry; record never opens a window")
    output_args(p, "print the summary as one JSON line")
    recorder_args(p)
    render_mode_args(p, RECORD_RENDER)
    nice_args(p)
    ray_args(p, "part files (one task each, --workers of them)")
    p.set_defaults(func=record_main)


def _replay_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="session file (.h5): a twin recording or a real-robot session")
    p.add_argument("--episode", type=int, action="append", help="episode to replay (repeatable; default all)")
    p.add_argument("--tolerance", type=float, default=0.0, help="tip deviation (mm) beyond which replay fails")
    p.add_argument("--bend-tolerance", type=float, default=0.0, help="bend deviation (deg) beyond which replay fails")
    p.add_argument("--frame-tolerance", type=float, default=0.0,
                   help="with --frames: grey levels by which a pixel may differ (frames recorded on another CPU type)")
    p.add_argument("--frames", action="store_true", help="also render and compare every frame")
    output_args(p)
    p.set_defaults(func=replay_main)


def _repair_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("files", nargs="+", help="session files (.h5); one still being written is refused")
    p.set_defaults(func=repair_main)


def _import_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mp4", required=True)
    p.add_argument("--csv", required=True, help="frame_time_s,command_time_s,M1,M2,M3,M4[,instruction,source,human_takeover]")
    p.add_argument("--out", required=True, help="real-robot session file to write (.h5)")
    p.add_argument("--phantom", help="phantom the session was recorded in")
    p.add_argument("--start-depth-mm", type=float, default=0.0)
    p.add_argument("--start-bend-deg", type=float, nargs=2, default=(0.0, 0.0), metavar=("UD", "LR"))
    p.add_argument("--control-hz", type=float, default=20.0)
    p.add_argument("--robot", default="", help="free text: which robot")
    p.set_defaults(func=import_main)


def _compare_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("session", help="real-robot session (.h5), or a folder of them (one summary table)")
    p.add_argument("--out", required=True, help="folder for compare.mp4, axes.png, compare.html, compare.json")
    p.add_argument("--screenshot", action="store_true",
                   help="also save the HTML report as a headless Chromium shows it (compare.png)")
    p.add_argument("--phantom", help="default: the one the file names")
    p.add_argument("--no-search", action="store_true", help="skip the latency/scale search")
    p.add_argument("--no-video", action="store_true")
    output_args(p)
    p.set_defaults(func=compare_main)


def _calibrate_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("sessions", nargs="+", help="real-robot sessions (.h5)")
    p.add_argument("--phantom", help="default: the one each file names")
    p.add_argument("--out", required=True, help="calibration file to write (.json)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=calibrate_main)


def _bench_record_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--phantom", default="colon", help=PHANTOMS_HELP)
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--compression", default=FRAME_COMPRESSIONS[0], choices=FRAME_COMPRESSIONS)
    p.add_argument("--episodes", type=int, default=0,
                   help="instead: run `record` itself for this many episodes with each renderer (PyBullet's, gl, "
                        "gl pipelined) on one worker, and report steps per second and per CPU second")
    p.add_argument("--seed", type=int, default=0, help="with --episodes: the recording's seed")
    p.add_argument("--json", action="store_true", help="accepted; the output is always JSON")
    p.set_defaults(func=bench_record_main)


def _bench_search_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--phantom", default="colon", help=PHANTOMS_HELP)
    p.add_argument("--ticks", type=int, default=240, help="session length in 20 Hz control steps (default 240)")
    p.add_argument("--session", help="search this real-session file (.h5) instead of a twin-made one")
    p.add_argument("--latency-ms", type=float, default=150.0)
    p.add_argument("--axial-scale", type=float, default=1.1)
    p.add_argument("--bend-scale", type=float, default=0.95)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="accepted; the output is always JSON")
    p.set_defaults(func=bench_search_main)


def export_main(args) -> int:
    from teleop.sessions.lerobot import export_lerobot

    files = [p for s in args.sessions for p in (sorted(Path(s).glob("*.h5")) if Path(s).is_dir() else [Path(s)])]
    info = export_lerobot(files, args.out, progress=not args.quiet)
    short = {"out": args.out, "format": f"lerobot {info['codebase_version']}", "episodes": info["total_episodes"],
             "frames": info["total_frames"], "tasks": info["total_tasks"], "fps": info["fps"]}
    print(json.dumps(short) if args.json else json.dumps(short, indent=2))
    return 0


def _export_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("sessions", nargs="+", help="session files (.h5), or folders of them, in the order to export")
    p.add_argument("--format", required=True, choices=["lerobot"],
                   help="lerobot: a LeRobotDataset v3 folder (parquet, AV1 MP4, meta/; docs/session_format.md)")
    p.add_argument("--out", required=True, help="the dataset folder to write (new or empty)")
    output_args(p)
    p.set_defaults(func=export_main)


COMMANDS = [
    Command("teleop", "drive the twin in a window (keyboard, gamepad or input script), optionally recording",
            _teleop_flags),
    Command("record", "headless demonstrations by the demonstrator (the scripted driver), on all cores (HDF5)",
            _record_flags),
    Command("replay", "re-drive the twin with a session's actions and report the deviation; a real-robot session: "
                      "the twin's frame similarity against its stored floor", _replay_flags),
    Command("repair", "clear the open-for-write flag a killed recording left, so that plain h5py, HDFView and other "
                      "HDF5 tools open the file (as h5clear -s)", _repair_flags),
    Command("import", "an MP4 of the tip camera + a CSV of the host loop -> a real-robot session (.h5)",
            _import_flags),
    Command("compare", "play a real-robot session through the twin: side-by-side video, axis plots, similarity, "
                       "latency and scale", _compare_flags),
    Command("calibrate", "fit mm/deg per motor unit and latency to real sessions; writes a calibration file for "
                         "--calibration", _calibrate_flags),
    Command("export", "sessions out to the field's tools: --format lerobot writes a LeRobotDataset v3 folder",
            _export_flags),
]
BENCHES = [
    Command("record", "recorder write rate with 480x480 frames (frames_per_s, mb_per_min)", _bench_record_flags),
    Command("search", "compare/calibrate's latency and scale search on a twin-made session with known distortions: "
                      "seconds, replays, what it found", _bench_search_flags),
]
