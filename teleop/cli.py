"""The teleop layer's subcommands: `teleop`, `record`, `replay` and `bench record`.
Each is a `main(args)`; the loops live in library modules."""

from __future__ import annotations

import json
import sys

from teleop.errors import SessionError

DEVICE_TYPES = ("keyboard", "gamepad", "script")


def _recorder(args):
    from teleop.session_writer import RecorderConfig

    return RecorderConfig(frames=not args.no_frames, compression=args.compression)


def teleop_main(args) -> int:
    from teleop.devices.config import GamepadConfig, KeyboardConfig, ScriptConfig
    from teleop.teleop_app import TeleopConfig, run_teleop

    if args.device == "script" and not args.script:
        raise SessionError("--device script needs --script FILE (timed key/axis events)")
    device = {"keyboard": lambda: KeyboardConfig(), "gamepad": lambda: GamepadConfig(),
              "script": lambda: ScriptConfig(path=args.script)}[args.device]()
    result = run_teleop(TeleopConfig(phantom=args.phantom, phantom_seed=args.phantom_seed, seed=args.seed,
                                     device=device, autopilot=args.autopilot,
                                     autopilot_options={"checkpoint": getattr(args, "checkpoint", None)},
                                     record=args.record,
                                     steps=args.steps, screenshot=args.screenshot, recorder=_recorder(args)))
    print(json.dumps(result))
    return 0


def record_main(args) -> int:
    from teleop.recording import RecordConfig, record

    cfg = RecordConfig(phantom=args.phantom, phantom_seed=args.phantom_seed, episodes=args.episodes, seed=args.seed,
                       retract_fraction=args.retract_fraction, max_steps=args.max_steps, workers=args.workers,
                       recorder=_recorder(args))
    summary = record(cfg, args.out, progress=not args.quiet)
    short = {k: summary[k] for k in ("phantom", "files", "steps", "success_rate", "sheet") if k in summary}
    short["episodes"] = len(summary["episodes"])
    print(json.dumps(short) if args.json else json.dumps(short, indent=2))
    return 0 if summary["success_rate"] == 1.0 else 1


def replay_main(args) -> int:
    from teleop.replay import replay_session

    report = replay_session(args.session, episodes=args.episode, tolerance_mm=args.tolerance,
                            bend_tolerance_deg=args.bend_tolerance, frames=args.frames, progress=not args.quiet)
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


def bench_record_main(args) -> int:
    from teleop.bench import bench_record

    print(json.dumps(bench_record(args.phantom, args.steps, args.compression)))
    return 0


def add_phantom_args(p) -> None:
    p.add_argument("--phantom", default="colon", help="colon, lung or stomach (default colon)")
    p.add_argument("--phantom-seed", type=int, default=0, help="seed of the procedural phantom")


def register(sub, bench_sub) -> None:
    from teleop.recording import default_workers
    from teleop.session_writer import COMPRESSORS

    def recorder_args(p):
        p.add_argument("--no-frames", action="store_true", help="leave the 480x480 frames out (physics only)")
        p.add_argument("--compression", default="blosc-lz4-bitshuffle", choices=sorted(COMPRESSORS),
                       help="frame compressor (default blosc-lz4-bitshuffle)")

    p = sub.add_parser("teleop", help="drive the twin in a window (keyboard, gamepad or input script), optionally recording")
    add_phantom_args(p)
    p.add_argument("--device", default="keyboard", choices=DEVICE_TYPES)
    p.add_argument("--script", help="input script for --device script (JSON of timed key/axis/button events)")
    p.add_argument("--autopilot", help="what the hand-off key (P) gives control to: expert, or policy "
                                       "(EndoLIFT, with the trigger supervisor)")
    p.add_argument("--record", help="session file (.h5) to record into")
    p.add_argument("--seed", type=int, default=0, help="reset seed of the first episode")
    p.add_argument("--steps", type=int, help="stop after this many control steps")
    p.add_argument("--screenshot", help="save the window as PNG at the end")
    recorder_args(p)
    p.set_defaults(func=teleop_main)

    p = sub.add_parser("record", help="headless demonstrations with the scripted expert, on all cores (HDF5)")
    add_phantom_args(p)
    p.add_argument("--episodes", type=int, default=4)
    p.add_argument("--out", required=True, help="folder for the session files")
    p.add_argument("--seed", type=int, default=0, help="seed of the episode plan")
    p.add_argument("--retract-fraction", type=float, default=0.5,
                   help="share of episodes where an urgent trigger switches to retraction (default 0.5)")
    p.add_argument("--max-steps", type=int, default=1500, help="per episode")
    p.add_argument("--workers", type=int, default=default_workers(),
                   help="processes, one session file each (default: 2, or 1 on a one-core machine)")
    p.add_argument("--headless", action="store_true", help="accepted for symmetry; record never opens a window")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    recorder_args(p)
    p.set_defaults(func=record_main)

    p = sub.add_parser("replay", help="re-drive the twin with a session's actions and report the deviation")
    p.add_argument("session", help="session file (.h5)")
    p.add_argument("--episode", type=int, action="append", help="episode to replay (repeatable; default all)")
    p.add_argument("--tolerance", type=float, default=0.0, help="tip deviation (mm) beyond which replay fails")
    p.add_argument("--bend-tolerance", type=float, default=0.0, help="bend deviation (deg) beyond which replay fails")
    p.add_argument("--frames", action="store_true", help="also render and compare every frame")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=replay_main)

    p = bench_sub.add_parser("record", help="recorder write rate with 480x480 frames (frames_per_s, mb_per_min)")
    p.add_argument("--phantom", default="colon")
    p.add_argument("--steps", type=int, default=600)
    p.add_argument("--compression", default="blosc-lz4-bitshuffle", choices=sorted(COMPRESSORS))
    p.add_argument("--json", action="store_true", help="accepted; the output is always JSON")
    p.set_defaults(func=bench_record_main)
