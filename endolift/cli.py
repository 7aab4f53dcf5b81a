"""`endolift-twin`: one entry point, one subcommand per job. Each layer registers its own
subcommands; bad input ends in a one-line `error: ...` and exit status 2."""

from __future__ import annotations

import argparse
import os
import sys


def build_parser() -> argparse.ArgumentParser:
    from endolift import commands as policy_cli
    from teleop import cli as teleop_cli
    from twin import cli as twin_cli

    parser = argparse.ArgumentParser(prog="endolift-twin", description=(
        "Digital twin of a bidirectional flexible-endoscope robot (feeding unit + two-axis bending tip) "
        "in colon, lung and stomach phantoms, with a 480x480 tip camera."))
    parser.add_argument("--calibration", metavar="FILE",
                        help="motor calibration fitted to a robot (endolift-twin calibrate): every twin uses it")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    bench = sub.add_parser("bench", help="speed measurements, printed as JSON")
    bench_sub = bench.add_subparsers(dest="bench", required=True, metavar="WHAT")
    twin_cli.register(sub, bench_sub)
    teleop_cli.register(sub, bench_sub)
    policy_cli.register(sub, bench_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")    # no display: windows draw off-screen
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    args.argv = argv
    from twin.errors import TwinError

    try:
        if args.calibration:
            from twin.calibration import ENV, load_calibration
            load_calibration(args.calibration)                   # a bad file fails here, in one line
            os.environ[ENV] = os.path.abspath(args.calibration)  # worker processes inherit it
        return int(args.func(args) or 0)
    except TwinError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # python -m endolift.cli
    sys.exit(main())
