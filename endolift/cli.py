"""`endolift-twin`: one entry point, one subcommand per job. Each layer lists its own
commands (`twin.cli.COMMANDS`, `teleop.cli.COMMANDS`, and the policy layer's here: `train`,
`distill`, `relabel`, `handoff`, `dagger`, `eval offline`, `eval closed-loop`, `bench
policy`); a command's flags, and the modules they need, are added only when it is the one
asked for, so `endolift-twin --help` loads no simulator. Flags of a config come from the
config itself (`twin.flags`). Each command is a `main(args)`; the loops live in library
modules. Bad input ends in a one-line `error: ...` and exit status 2."""

from __future__ import annotations

import argparse
import faulthandler
import json
import os
import shlex
import sys
from dataclasses import replace
from pathlib import Path

from teleop import cli as teleop_cli
from twin import cli as twin_cli
from twin.config import REALTIME_RENDER
from twin.cli import Command, demonstrator_args, demonstrator_config, output_args, phantom_args, render_mode_args
from twin.flags import add_flags, from_args


def _policy(spec, variant=None, realtime=False):
    """Any policy (`load_policy`: a folder, module:Class) for `spec`, else the shipped one
    (`realtime`: its distilled student); `variant` refuses an EndoLIFT of another variant."""
    from endolift.errors import PolicyError
    from endolift.policy import Policy
    from endolift.policies import load_policy

    if not spec:
        return Policy.shipped(variant, realtime)
    policy = load_policy(spec)
    if variant is not None and getattr(getattr(policy, "cfg", None), "variant", variant) != variant:
        raise PolicyError(f"policy {spec} is a {policy.cfg.variant!r} policy, expected {variant!r}")
    return policy


def parse_ablations(text: str) -> tuple[tuple[str, ...], ...]:
    """"frames" -> one arm with grey frames; "none,frames,route+proprio" -> three arms."""
    from endolift.errors import PolicyError
    from endolift.runtime.policy_runtime import ABLATIONS

    arms = []
    for arm in (a.strip() for a in text.split(",")):
        names = () if arm in ("", "none") else tuple(x.strip() for x in arm.split("+"))
        if bad := [x for x in names if x not in ABLATIONS]:
            raise PolicyError(f"--ablate: unknown input {bad[0]!r}; choose from none, {', '.join(ABLATIONS)} "
                              f"(join with + to ablate several at once, separate arms with commas)")
        arms.append(names)
    return tuple(dict.fromkeys(arms))


def _command(args) -> str:
    return "endolift-twin " + shlex.join(args.argv)      # stored in the policy's metadata


# -- commands ------------------------------------------------------------------------------
def train_main(args) -> int:
    from endolift.errors import PolicyError
    from endolift.policy.config import preset
    from endolift.training.trainer import TrainConfig, train

    cfg = from_args(TrainConfig, args, data=args.data[0] if len(args.data) == 1 else tuple(args.data), out=args.out)
    model_cfg = preset(args.preset, args.variant, weights=args.weights)
    sizes = {k: v for k, v in (("image_size", args.image_size), ("patch_size", args.patch_size)) if v is not None}
    model_cfg = replace(model_cfg, backbone=replace(model_cfg.backbone, **sizes), proprio=args.proprio,
                        route=args.route)
    if args.stage == "condition" and not args.init:
        raise PolicyError("--stage condition needs --init POLICY_DIR (the base-trained policy)")
    folder = train(model_cfg, cfg, init=args.init, progress=not args.quiet, command=_command(args))
    print(json.dumps({"policy": str(folder), "metrics": f"{args.out}/metrics.csv", "plot": f"{args.out}/metrics.png"}))
    return 0


def distill_main(args) -> int:
    from endolift.training.distill import DistillConfig, distill

    cfg = from_args(DistillConfig, args, teacher=args.teacher, data=tuple(args.data), out=args.out)
    print(json.dumps(distill(cfg, progress=not args.quiet, command=_command(args))))
    return 0


def relabel_main(args) -> int:
    from endolift.training.data import find_sessions
    from endolift.training.relabel import relabel_sessions

    files = [f for folder in args.data for f in find_sessions(folder)]
    results = relabel_sessions(files, demonstrator_config(args), workers=args.workers, progress=not args.quiet,
                               retraction=args.retraction)
    done = [r for r in results if r["labelled"]]
    print(json.dumps({"sessions": len(results), "labelled": len(done), "steps": sum(r["steps"] for r in done),
                      "already_labelled": len(results) - len(done)}))
    return 0


def handoff_main(args) -> int:
    from tqdm import tqdm

    from endolift.runtime.handoff import HandoffConfig, handoff_rows, run_handoff
    from endolift.runtime.timeline import timeline_figure
    from endolift.runtime.trigger_report import format_table
    from teleop.sessions.contact_sheet import steps_sheet

    policy = _policy(args.checkpoint, args.variant, realtime=True)
    cfg = HandoffConfig(phantom=args.phantom, phantom_seed=args.phantom_seed, seed=args.seed,
                        realtime=not args.lockstep, max_s=args.max_s, render_mode=twin_cli.render_mode(args))
    bar = tqdm(total=int(cfg.max_s * 20), desc=f"hand-off {args.phantom}", unit="step", disable=args.quiet,
               mininterval=1.0)

    def progress(obs, phase):
        bar.update(1)
        if obs.step % 10 == 0:
            bar.set_postfix(phase=phase, refresh=False)

    try:
        report = run_handoff(cfg, policy, args.out, window=not args.headless, progress=progress)
    finally:
        bar.close()
    out = Path(args.out)
    report["timeline"] = str(timeline_figure(report["session"], out / "vitals.csv", out / "handoff_timeline.png"))
    report["sheet"] = str(steps_sheet(report["session"], handoff_rows(report), out / "handoff_sheet.png"))
    if not args.no_video:
        from teleop.sessions.video import session_video
        report["video"] = str(session_video(report["session"], out / "handoff.mp4", progress=not args.quiet))
    if args.json:
        print(json.dumps({k: v for k, v in report.items() if k != "config"}, ensure_ascii=False))
    else:
        print(format_table(report))
        print(f"outcome: {report['outcome']}; session {report['session']}; timeline {report['timeline']}; "
              f"frames {report['sheet']}" + (f"; video {report['video']}" if "video" in report else ""))
    return 0        # a failed retraction is a result (success: false in the table and JSON), not an error


def closed_loop_evaluator(phantom: str, trials: int, seed: int, workers: int, progress: bool, motion: str = "none"):
    """DAgger's per-round measure: closed-loop navigation and triggered retraction in
    `phantom`, `trials` of each, the same starts every round, the wall moving as in the rollouts."""
    from endolift.evaluation.closed_loop import ClosedLoopConfig, run_closed_loop

    def evaluate(policy: str, folder: Path) -> dict:
        cfg = ClosedLoopConfig(phantoms=(phantom,), trials=trials, seed=seed, workers=workers, motion=motion)
        report = run_closed_loop(cfg, {folder.name: policy}, folder / "closed_loop", progress=progress)
        (folder / "closed_loop" / "closed_loop_report.json").write_text(json.dumps(report, indent=2))
        return {f"{c['mode']}-{c['phantom']}": c["rate"] for c in report["cells"]} | {"wall_s": report["wall_s"]}
    return evaluate


def dagger_main(args) -> int:
    from endolift.training.dagger import DaggerConfig, run_dagger

    seeds = tuple(int(s) for s in args.phantom_seeds.split(","))
    cfg = from_args(DaggerConfig, args, data=tuple(args.data), out=args.out, phantom_seeds=seeds,
                    demonstrator=demonstrator_config(args))
    evaluate = (closed_loop_evaluator(args.phantom, args.eval_trials, args.seed, args.workers, not args.quiet,
                                      args.motion)
                if args.eval_trials > 0 else None)
    summary = run_dagger(cfg, args.init, evaluate, progress=not args.quiet)
    short = {"policy": summary["policy"], "plot": summary.get("plot"),
             "rounds": [{k: r.get(k) for k in ("round", "beta", "rollout_success", "evaluation")}
                        for r in summary["rounds"]]}
    print(json.dumps(short) if args.json else json.dumps(short, indent=2))
    return 0


def eval_offline_main(args) -> int:
    from endolift.evaluation.offline import EvalConfig, evaluate

    result = evaluate(_policy(args.checkpoint), args.data, from_args(EvalConfig, args), progress=not args.quiet)
    result["checkpoint"] = args.checkpoint or "shipped"
    print(json.dumps(result) if args.json else json.dumps(result, indent=2, ensure_ascii=False))
    return 0


def eval_closed_loop_main(args) -> int:
    from endolift.errors import PolicyError
    from endolift.evaluation.closed_loop import ClosedLoopConfig, format_tables, run_closed_loop
    from endolift.policy import SHIPPED
    from endolift.policies import policy_label as _label
    from teleop.pacing import lower_priority
    from twin.phantoms.registry import NAMES

    first = args.checkpoint or str(SHIPPED)
    policies = {_label(first): first}
    if args.against:
        label = _label(args.against)
        policies[label if label not in policies else label + "-b"] = args.against
    phantoms = tuple(p.strip() for p in args.phantoms.split(",") if p.strip())
    bad = [p for p in phantoms if p not in NAMES]
    if bad or not phantoms:
        raise PolicyError(f"unknown phantom(s) {bad or args.phantoms!r}; choose from {', '.join(NAMES)}")
    if args.route_error_mm < 0:
        raise PolicyError(f"--route-error-mm must be >= 0, got {args.route_error_mm}")
    cfg = from_args(ClosedLoopConfig, args, phantoms=phantoms, ablate=parse_ablations(args.ablate))
    cfg = replace(cfg, runtime=replace(cfg.runtime, route_error_mm=args.route_error_mm))
    lower_priority(args.nice)
    report = run_closed_loop(cfg, policies, args.out, progress=not args.quiet, ray_address=args.ray)
    (Path(args.out) / "closed_loop_report.json").write_text(json.dumps(report, indent=2))
    if args.json:
        print(json.dumps(report))
    else:
        print(format_tables(report))
        print("transition graphs: " + ", ".join(report["transition_graphs"].values()))
    return 0


def baseline_train_main(args) -> int:
    from endolift.baselines.model import baseline_config
    from endolift.training.baseline import BaselineTrainConfig, train_baseline

    cfg = from_args(BaselineTrainConfig, args, data=tuple(args.data), out=args.out)
    model_cfg = baseline_config(args.method, args.image_size, args.patch_size, args.weights)
    folder = train_baseline(model_cfg, cfg, progress=not args.quiet, command=_command(args))
    print(json.dumps({"policy": str(folder), "metrics": f"{args.out}/metrics.csv", "plot": f"{args.out}/metrics.png"}))
    return 0


def paper_main(args) -> int:
    from endolift.errors import PolicyError
    from endolift.evaluation import paper_values as P
    from endolift.evaluation.offline import EvalConfig
    from endolift.evaluation.paper import ROUTE_CUE, PaperConfig, run_paper, shipped_methods
    from teleop.pacing import lower_priority

    if args.method:
        methods = []
        for m in args.method:
            label, sep, spec = m.partition("=")
            if not sep or not label.strip() or not spec.strip():
                raise PolicyError(f"--method {m!r}: give LABEL=SPEC (a policy folder or module:Class)")
            methods.append((label.strip(), spec.strip()))
    else:
        methods, missing = shipped_methods()
        if missing:
            print(f"paper: not in this checkout, so no twin row: {', '.join(missing)} "
                  f"(their model cards say how they are made)", file=sys.stderr)
    split = lambda text: tuple(x.strip() for x in text.split(",") if x.strip())  # noqa: E731
    labels = [label for label, _ in methods]
    # the defaults name the two EndoLIFT rows: those of them that are among the methods
    ablate = split(args.ablate_frames) if args.ablate_frames is not None else tuple(
        m for m in (P.ENDOLIFT, ROUTE_CUE) if m in labels)
    handoff = args.handoff if args.handoff is not None else (P.ENDOLIFT if P.ENDOLIFT in labels else None)
    cfg = from_args(PaperConfig, args, methods=tuple(methods), data=args.data, phantoms=split(args.phantoms),
                    ablate_frames=ablate, handoff=handoff or None, eval=from_args(EvalConfig, args))
    lower_priority(args.nice)
    res = run_paper(cfg, args.out, progress=not args.quiet)
    out = Path(args.out)
    summary = {"markdown": str(out / "paper.md"), "html": str(out / "paper.html"), "json": str(out / "paper.json"),
               "figures": res.figures, "wall_s": res.wall_s}
    if args.screenshot:
        from teleop.real.browser import screenshot

        summary["screenshot"] = str(screenshot(out / "paper.html", out / "paper_page.png"))
    print(json.dumps(summary))
    return 0


def bench_policy_main(args) -> int:
    from endolift.bench import bench_policy

    print(json.dumps(bench_policy(args.checkpoint, args.runs, args.batch, args.threads, not args.alone,
                                  twin_cli.render_mode(args))))
    return 0


# -- flags ---------------------------------------------------------------------------------
def checkpoint_args(p: argparse.ArgumentParser, default: str = "the shipped checkpoint") -> None:
    p.add_argument("--checkpoint", help=f"policy folder (default: {default})")


def policy_args(p: argparse.ArgumentParser, default: str = "the shipped policy") -> None:
    p.add_argument("--policy", "--checkpoint", dest="checkpoint", metavar="FOLDER|module:Class",
                   help=f"any policy: an EndoLIFT or baseline folder, or a class implementing "
                        f"endolift.policy.interface (default: {default})")


def _train_flags(p: argparse.ArgumentParser) -> None:
    from endolift.policy.config import VARIANTS
    from endolift.training.trainer import TrainConfig

    p.add_argument("--data", required=True, action="append",
                   help="folder of session files (with frames); repeat it to train on several; or one "
                        "LeRobotDataset v3 folder (docs/teleop.md#from-a-lerobotdataset-folder)")
    p.add_argument("--out", required=True, help="run folder: checkpoints, metrics.csv, metrics.png, policy/")
    p.add_argument("--preset", default="cpu", choices=["cpu", "paper", "dummy"])
    p.add_argument("--variant", default="endolift", choices=VARIANTS)
    p.add_argument("--weights", help="paper preset: local folder (or HF cache id) of PaliGemma 2 weights")
    p.add_argument("--image-size", type=int, help="policy frame side in px (default: the preset's)")
    p.add_argument("--patch-size", type=int, help="vision patch side in px (default: the preset's)")
    p.add_argument("--proprio", action="store_true",
                   help="add the robot's proprioception (depth and bend, achieved and commanded) to the state")
    p.add_argument("--route", action="store_true",
                   help="add the route cue (the planned route's direction from the tip, twin.route) to the state; "
                        "with --init from a policy without it, its input starts at zero weight")
    p.add_argument("--init", help="policy folder to start from (conditioning stage; --stage modeflag: the EndoLIFT)")
    add_flags(p, TrainConfig)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=train_main)


def _distill_flags(p: argparse.ArgumentParser) -> None:
    from endolift.training.distill import DistillConfig

    p.add_argument("--teacher", required=True, help="policy folder to distil (a cpu-preset policy)")
    p.add_argument("--data", required=True, action="append",
                   help="folder of session files whose frames the teacher labels; repeat it for several")
    p.add_argument("--out", required=True, help="run folder: metrics.csv, metrics.png, policy/")
    add_flags(p, DistillConfig)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=distill_main)


def _relabel_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("data", nargs="+", help="session files or folders")
    p.add_argument("--retraction", action="store_true",
                   help="instead: re-label every state's retraction (actual or counterfactual) with the demonstrator "
                        "as now configured, for a changed urgent retraction; the advance labels stay")
    demonstrator_args(p, steering=False)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=relabel_main)


def _handoff_flags(p: argparse.ArgumentParser) -> None:
    from endolift.policy.config import VARIANTS

    phantom_args(p, lumen=False)
    p.add_argument("--seed", type=int, default=0, help="reset seed (target, start pose) and supervisor noise")
    p.add_argument("--out", required=True, help="folder for handoff.h5, handoff.mp4, handoff_timeline.png, ...")
    policy_args(p, "the shipped policy's distilled student, endolift/checkpoints/endolift-cpu-distilled")
    p.add_argument("--variant", choices=VARIANTS, help="refuse a checkpoint of another variant")
    p.add_argument("--headless", action="store_true", help="no window (without it, the teleop window shows it live)")
    p.add_argument("--lockstep", action="store_true",
                   help="reproducible: inference inline with a fixed 2-step delay, no wall-clock pacing")
    p.add_argument("--max-s", type=float, default=100.0, help="scenario time limit (session seconds)")
    render_mode_args(p, REALTIME_RENDER)
    p.add_argument("--no-video", action="store_true")
    output_args(p, "print the report as one JSON object")
    p.set_defaults(func=handoff_main)


def _dagger_flags(p: argparse.ArgumentParser) -> None:
    from endolift.training.dagger import DaggerConfig

    p.add_argument("--phantom-seeds", default="0", help="comma-separated procedural phantom seeds, cycled")
    p.add_argument("--out", required=True, help="run folder: round_XX/ (sessions, policy, evaluation), dagger.json")
    p.add_argument("--init", required=True, help="policy folder to start from (trained on the demonstrations)")
    p.add_argument("--data", required=True, action="append", help="the demonstrations (repeatable)")
    p.add_argument("--eval-trials", type=int, default=10, help="closed-loop trials per mode and round (0: none)")
    add_flags(p, DaggerConfig)
    demonstrator_args(p, steering=False)
    output_args(p)
    p.set_defaults(func=dagger_main)


def _eval_offline_flags(p: argparse.ArgumentParser) -> None:
    from endolift.evaluation.offline import EvalConfig

    policy_args(p)
    p.add_argument("--data", required=True, help="folder of session files; its test split is evaluated")
    add_flags(p, EvalConfig)
    output_args(p)
    p.set_defaults(func=eval_offline_main)


def _eval_closed_loop_flags(p: argparse.ArgumentParser) -> None:
    from endolift.evaluation.closed_loop import ClosedLoopConfig

    policy_args(p)
    p.add_argument("--against", metavar="FOLDER|module:Class",
                   help="second policy to compare with (two-sided Fisher exact tests)")
    p.add_argument("--ablate", default="none", metavar="ARMS",
                   help="input ablations, each an arm beside the intact one or instead of it: frames (uniform grey), "
                        "route (the route cue straight ahead), proprio (held at its start value); e.g. none,frames "
                        "or frames+route (default none)")
    p.add_argument("--phantoms", default="colon,lung,stomach", help="comma-separated (default colon,lung,stomach)")
    p.add_argument("--out", default="out/closed-loop", help="folder for trial sessions, graphs and the report")
    add_flags(p, ClosedLoopConfig)
    p.add_argument("--route-error-mm", type=float, default=0.0,
                   help="a route-cue policy's planned route misregistered by this much, in a direction drawn per trial")
    teleop_cli.nice_args(p)
    teleop_cli.ray_args(p, "trials (one task each)")
    output_args(p)
    p.set_defaults(func=eval_closed_loop_main)


def _baseline_train_flags(p: argparse.ArgumentParser) -> None:
    from endolift.baselines.model import METHODS
    from endolift.training.baseline import BaselineTrainConfig

    p.add_argument("--method", required=True, choices=list(METHODS),
                   help="dino-mlp: DINOv2 + MLP; qwen-mlp: Qwen3-VL + MLP; qwen-groot: Qwen3-VL + GR00T-style flow head")
    p.add_argument("--data", required=True, action="append", help="folder of session files (repeatable)")
    p.add_argument("--out", required=True, help="run folder: checkpoints, metrics.csv, metrics.png, policy/")
    p.add_argument("--image-size", type=int, default=64, help="frame side in px (EndoLIFT's CPU recipe: 64)")
    p.add_argument("--patch-size", type=int, default=8, help="vision patch side in px")
    p.add_argument("--weights", help="local folder of real encoder weights (Dinov2Model or Qwen3-VL); "
                                     "default: random init at the CPU size")
    add_flags(p, BaselineTrainConfig)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=baseline_train_main)


def _paper_flags(p: argparse.ArgumentParser) -> None:
    from endolift.evaluation.offline import EvalConfig
    from endolift.evaluation.paper import PaperConfig

    p.add_argument("--out", required=True, help="folder for paper.md, paper.html, paper.json, PNGs and the trials")
    p.add_argument("--method", action="append", metavar="LABEL=SPEC",
                   help="a method and its policy (repeatable; a label of the paper's tables is its row, e.g. "
                        "'EndoLIFT=FOLDER'); default: every shipped method")
    p.add_argument("--data", help="test sessions for the offline figures (default: record them)")
    p.add_argument("--phantoms", default="colon,lung,stomach", help="closed-loop phantoms, comma-separated")
    p.add_argument("--ablate-frames", metavar="LABELS",
                   help="methods also run in closed loop with uniform grey frames, comma-separated ('' none; "
                        "default: EndoLIFT and EndoLIFT + route cue, where among the methods)")
    p.add_argument("--handoff", help="the method of the hand-off table ('' none; default: EndoLIFT, where among them)")
    p.add_argument("--screenshot", action="store_true", help="also paper_page.png: the page in headless Chromium")
    add_flags(p, PaperConfig)
    add_flags(p, EvalConfig)           # the offline figures' bootstrap, pools and split of --data
    teleop_cli.nice_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=paper_main)


def _bench_policy_flags(p: argparse.ArgumentParser) -> None:
    checkpoint_args(p, "the real-time loops' policy, the shipped one's distilled student")
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--batch", type=int, default=2, choices=[1, 2],
                   help="instructions per chunk (the runtime plans 2: the active one and the standby)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the runtime's inference uses 1)")
    p.add_argument("--alone", action="store_true", help="skip the measurement with the twin running beside it")
    render_mode_args(p)
    p.add_argument("--json", action="store_true", help="accepted; the output is always JSON")
    p.set_defaults(func=bench_policy_main)


COMMANDS = [
    Command("train", "train the EndoLIFT policy on recorded sessions (base or conditioning stage)", _train_flags),
    Command("distill", "a smaller action expert trained to reproduce a policy's chunks (the teacher's backbone "
                       "kept), so a chunk fits in one control step on a CPU", _distill_flags),
    Command("relabel", "counterfactual labels: replay sessions and store the demonstrator's action under the other "
                       "axial mode at every state (steps/label_other)", _relabel_flags),
    Command("handoff", "main demo: operator -> EndoLIFT hand-off, triggered retraction, the ex-vivo table "
                       "(session, video, timeline)", _handoff_flags),
    Command("paper", "the paper's evaluation for every method (offline, instruction generalization, closed loop, "
                     "hand-off), each number beside the paper's: Markdown, HTML, PNGs", _paper_flags),
    Command("dagger", "DAgger: roll the policy out in the twin, label every visited state with the demonstrator's "
                      "action, aggregate, fine-tune; per round a closed-loop result", _dagger_flags),
]
EVALS = [
    Command("offline", "paper metrics with 95% episode-bootstrap intervals, and the diagnostics",
            _eval_offline_flags),
    Command("closed-loop", "navigation and triggered-retraction trials per phantom: success with exact CIs, "
                           "Fisher tests (--against), transition graphs", _eval_closed_loop_flags),
]
BASELINES = [Command("train", "train one of the paper's baselines on recorded sessions, on the paper's inputs "
                              "(frame, instruction, previous action)", _baseline_train_flags)]
BENCHES = [Command("policy", "chunk latency (prefix + 20 Euler steps) alone and beside the twin, and parameter "
                             "counts", _bench_policy_flags)]
GROUPS = {  # a command holding subcommands: its help, its subcommands
    "eval": ("evaluate a policy: offline metrics, or closed-loop trials in the twin", EVALS),
    "baseline": ("the paper's baselines: DINOv2 + MLP, Qwen3-VL + MLP, Qwen3-VL + GR00T", BASELINES),
    "bench": ("speed measurements, printed as JSON", twin_cli.BENCHES + teleop_cli.BENCHES + BENCHES),
}


def _asked(argv: list[str]) -> list[str]:
    """The command words of `argv` (before any flag of the command, global flags skipped)."""
    words, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--calibration":
            skip = True
        elif a.startswith("-"):
            if words:
                break
        else:
            words.append(a)
            if words[0] not in GROUPS or len(words) == 2:
                break
    return words


def _add(sub, commands: list[Command], asked: str | None) -> None:
    for cmd in commands:
        p = sub.add_parser(cmd.name, aliases=list(cmd.aliases), help=cmd.help.replace("%", "%%"),
                           description=cmd.help.replace("%", "%%"))
        if asked in (cmd.name, *cmd.aliases):
            cmd.flags(p)


def build_parser(argv: list[str] = ()) -> argparse.ArgumentParser:
    """The parser for `argv`: every command listed, the asked one's flags added."""
    asked = _asked(list(argv)) + [None, None]
    parser = argparse.ArgumentParser(prog="endolift-twin", description=(
        "Digital twin of a bidirectional flexible-endoscope robot (feeding unit + two-axis bending tip) "
        "in colon, lung and stomach phantoms, with a 480x480 tip camera, and the EndoLIFT policy."))
    parser.add_argument("--calibration", metavar="FILE",
                        help="motor calibration fitted to a robot (endolift-twin calibrate): every twin uses it")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add(sub, twin_cli.COMMANDS + teleop_cli.COMMANDS + COMMANDS, asked[0])
    for name, (help_, commands) in GROUPS.items():
        group = sub.add_parser(name, help=help_, description=help_)
        _add(group.add_subparsers(dest=name, required=True, metavar="WHAT"), commands,
             asked[1] if asked[0] == name else None)
    return parser


def _policy_autopilot(options: dict):
    """`teleop --autopilot policy`: EndoLIFT behind the receding-horizon runtime, with the
    trigger supervisor deciding the instruction (M, V and F feed its monitor and speech)."""
    from endolift.runtime.policy_runtime import PolicyRuntime
    from endolift.supervisor.trigger_supervisor import TriggerSupervisor

    return PolicyRuntime(_policy(options.get("checkpoint"), realtime=True)), TriggerSupervisor()


def main(argv: list[str] | None = None) -> int:
    if not faulthandler.is_enabled():   # a crash in native code (PyBullet, Mesa, SDL) prints each thread's stack
        faulthandler.enable(sys.__stderr__)
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")    # no display: windows draw off-screen
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(argv).parse_args(argv)
    args.argv = argv
    from teleop.autopilots import AUTOPILOTS
    from twin.errors import TwinError

    AUTOPILOTS["policy"] = _policy_autopilot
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
