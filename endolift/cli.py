"""`endolift-twin`: one entry point, one subcommand per job. The twin and teleop layers
register their own subcommands (`twin.cli`, `teleop.cli`); the policy layer's are here:
`train`, `handoff`, `eval offline`, `eval closed-loop` and `bench policy`. Each is a
`main(args)`; the loops live in library modules. Bad input ends in a one-line
`error: ...` and exit status 2."""

from __future__ import annotations

import argparse
import faulthandler
import json
import os
import shlex
import sys
from dataclasses import replace
from pathlib import Path


def train_main(args) -> int:
    from endolift.policy.config import preset
    from endolift.training.trainer import TrainConfig, train

    cfg = TrainConfig(data=args.data[0] if len(args.data) == 1 else tuple(args.data), out=args.out, steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                      seed=args.seed, stage=args.stage, val_every=args.val_every, ckpt_every=args.ckpt_every,
                      condition_frames=args.condition_frames, anchor_fraction=args.anchor_fraction,
                      loader_workers=args.loader_workers, skip_failed=args.skip_failed,
                      counterfactual=args.counterfactual, train_language=args.train_language,
                      prior_fraction=args.prior_fraction, mirror=args.mirror, color_jitter=args.color_jitter,
                      distractors=args.distractors, word_dropout=args.word_dropout,
                      paraphrase_fraction=args.paraphrase_fraction, device=args.device)
    model_cfg = preset(args.preset, args.variant, weights=args.weights)
    sizes = {k: v for k, v in (("image_size", args.image_size), ("patch_size", args.patch_size)) if v is not None}
    model_cfg = replace(model_cfg, backbone=replace(model_cfg.backbone, **sizes), proprio=args.proprio,
                        route=args.route)
    if args.stage == "condition" and not args.init:
        from endolift.errors import PolicyError
        raise PolicyError("--stage condition needs --init POLICY_DIR (the base-trained policy)")
    command = "endolift-twin " + shlex.join(args.argv)      # stored in the policy's metadata
    folder = train(model_cfg, cfg, init=args.init, progress=not args.quiet, command=command)
    print(json.dumps({"policy": str(folder), "metrics": f"{args.out}/metrics.csv", "plot": f"{args.out}/metrics.png"}))
    return 0


def distill_main(args) -> int:
    from endolift.training.distill import DistillConfig, distill

    cfg = DistillConfig(teacher=args.teacher, data=tuple(args.data), out=args.out, width=args.width, depth=args.depth,
                        heads=args.heads, frames=args.frames, steps=args.steps, batch_size=args.batch_size,
                        lr=args.lr, seed=args.seed, paraphrase_fraction=args.paraphrase_fraction)
    report = distill(cfg, progress=not args.quiet, command="endolift-twin " + shlex.join(args.argv))
    print(json.dumps(report))
    return 0


def _policy(path, variant=None, realtime=False):
    """`path`, else the shipped policy (`realtime`: its distilled student)."""
    from endolift.policy import Policy

    return Policy.load(path, variant) if path else Policy.shipped(variant, realtime)


def handoff_main(args) -> int:
    from tqdm import tqdm

    from endolift.runtime.handoff import HandoffConfig, handoff_rows, run_handoff
    from teleop.sessions.contact_sheet import steps_sheet
    from endolift.runtime.timeline import timeline_figure
    from endolift.runtime.trigger_report import format_table
    from twin.cli import render_mode

    policy = _policy(args.checkpoint, args.variant, realtime=True)
    cfg = HandoffConfig(phantom=args.phantom, phantom_seed=args.phantom_seed, seed=args.seed,
                        realtime=not args.lockstep, max_s=args.max_s, render_mode=render_mode(args))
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
        keep = {k: v for k, v in report.items() if k != "config"}
        print(json.dumps(keep, ensure_ascii=False))
    else:
        print(format_table(report))
        print(f"outcome: {report['outcome']}; session {report['session']}; timeline {report['timeline']}; "
              f"frames {report['sheet']}" + (f"; video {report['video']}" if "video" in report else ""))
    return 0        # a failed retraction is a result (success: false in the table and JSON), not an error


def eval_offline_main(args) -> int:
    from endolift.evaluation.offline import EvalConfig, evaluate

    policy = _policy(args.checkpoint)
    result = evaluate(policy, args.data, EvalConfig(bootstrap=args.bootstrap, split=args.split, pools=args.pools),
                      progress=not args.quiet)
    result["checkpoint"] = args.checkpoint or "shipped"
    print(json.dumps(result) if args.json else json.dumps(result, indent=2, ensure_ascii=False))
    return 0


def _label(path: str) -> str:
    """A readable name for a policy folder: its name, or its run's name for runs/X/policy."""
    p = Path(path).resolve()
    return p.parent.name if p.name == "policy" else p.name


def eval_closed_loop_main(args) -> int:
    from endolift.evaluation.closed_loop import ClosedLoopConfig, format_tables, run_closed_loop
    from endolift.policy import SHIPPED

    first = args.checkpoint or str(SHIPPED)
    policies = {_label(first): first}
    if args.against:
        label = _label(args.against)
        policies[label if label not in policies else label + "-b"] = args.against
    phantoms = tuple(p.strip() for p in args.phantoms.split(",") if p.strip())
    from twin.phantoms.registry import NAMES
    bad = [p for p in phantoms if p not in NAMES]
    if bad or not phantoms:
        from endolift.errors import PolicyError
        raise PolicyError(f"unknown phantom(s) {bad or args.phantoms!r}; choose from {', '.join(NAMES)}")
    if args.route_error_mm < 0:
        from endolift.errors import PolicyError
        raise PolicyError(f"--route-error-mm must be >= 0, got {args.route_error_mm}")
    cfg = ClosedLoopConfig(phantoms=phantoms, trials=args.trials, seed=args.seed, workers=args.workers,
                           render_px=args.render_px)
    cfg = replace(cfg, runtime=replace(cfg.runtime, route_error_mm=args.route_error_mm))
    from teleop.pacing import lower_priority
    lower_priority(args.nice)
    report = run_closed_loop(cfg, policies, args.out, progress=not args.quiet, ray_address=args.ray)
    (Path(args.out) / "closed_loop_report.json").write_text(json.dumps(report, indent=2))
    if args.json:
        print(json.dumps(report))
    else:
        print(format_tables(report))
        print("transition graphs: " + ", ".join(report["transition_graphs"].values()))
    return 0


def closed_loop_evaluator(phantom: str, trials: int, seed: int, workers: int, progress: bool):
    """DAgger's per-round measure: closed-loop navigation and triggered retraction in
    `phantom`, `trials` of each, the same starts every round."""
    from endolift.evaluation.closed_loop import ClosedLoopConfig, run_closed_loop

    def evaluate(policy: str, folder: Path) -> dict:
        cfg = ClosedLoopConfig(phantoms=(phantom,), trials=trials, seed=seed, workers=workers)
        report = run_closed_loop(cfg, {folder.name: policy}, folder / "closed_loop", progress=progress)
        (folder / "closed_loop" / "closed_loop_report.json").write_text(json.dumps(report, indent=2))
        return {f"{c['mode']}-{c['phantom']}": c["rate"] for c in report["cells"]} | {"wall_s": report["wall_s"]}
    return evaluate


def dagger_main(args) -> int:
    from endolift.training.dagger import DaggerConfig, run_dagger
    from twin.cli import retraction_config

    seeds = tuple(int(s) for s in args.phantom_seeds.split(","))
    cfg = DaggerConfig(data=tuple(args.data), out=args.out, phantom=args.phantom, phantom_seeds=seeds,
                       rounds=args.rounds, episodes_per_round=args.episodes_per_round, beta0=args.beta0,
                       beta_decay=args.beta_decay, seed=args.seed, finetune_steps=args.finetune_steps, lr=args.lr,
                       skip_failed=args.skip_failed, workers=args.workers, counterfactual=args.counterfactual,
                       prior_fraction=args.prior_fraction, mirror=args.mirror, color_jitter=args.color_jitter,
                       paraphrase_fraction=args.paraphrase_fraction, distractors=args.distractors,
                       word_dropout=args.word_dropout, label_memory=args.label_memory,
                       train_language=args.train_language,
                       demonstrator=retraction_config(args))
    evaluate = (closed_loop_evaluator(args.phantom, args.eval_trials, args.seed, args.workers, not args.quiet)
                if args.eval_trials > 0 else None)
    summary = run_dagger(cfg, args.init, evaluate, progress=not args.quiet)
    short = {"policy": summary["policy"], "plot": summary.get("plot"),
             "rounds": [{k: r.get(k) for k in ("round", "beta", "rollout_success", "evaluation")}
                        for r in summary["rounds"]]}
    print(json.dumps(short) if args.json else json.dumps(short, indent=2))
    return 0


def relabel_main(args) -> int:
    from endolift.training.data import find_sessions
    from endolift.training.relabel import relabel_sessions
    from twin.cli import retraction_config

    files = [f for folder in args.data for f in find_sessions(folder)]
    demonstrator = retraction_config(args)
    results = relabel_sessions(files, demonstrator, workers=args.workers, progress=not args.quiet,
                               retraction=args.retraction)
    done = [r for r in results if r["labelled"]]
    print(json.dumps({"sessions": len(results), "labelled": len(done), "steps": sum(r["steps"] for r in done),
                      "already_labelled": len(results) - len(done)}))
    return 0


def _paraphrase_args(p) -> None:
    p.add_argument("--paraphrase-fraction", type=float, default=0.0,
                   help="base stage: share of samples shown with a paraphrase of their mode (co-training; what it did "
                        "on the shipped checkpoint: README)")
    p.add_argument("--distractors", action="store_true",
                   help="paraphrases also joined with a distractor: a scene clause, a reason or the other mode negated")
    p.add_argument("--word-dropout", type=float, default=0.0,
                   help="paraphrases: each word (Chinese: character) left out with this probability, at least one kept")


def bench_policy_main(args) -> int:
    from endolift.policy.bench import bench_policy

    from twin.cli import render_mode

    print(json.dumps(bench_policy(args.checkpoint, args.runs, args.batch, args.threads, not args.alone,
                                  render_mode(args))))
    return 0


def _policy_autopilot(options: dict):
    """`teleop --autopilot policy`: EndoLIFT behind the receding-horizon runtime, with the
    trigger supervisor deciding the instruction (M, V and F feed its monitor and speech)."""
    from endolift.runtime.policy_runtime import PolicyRuntime
    from endolift.supervisor.trigger_supervisor import TriggerSupervisor

    return PolicyRuntime(_policy(options.get("checkpoint"), realtime=True)), TriggerSupervisor()


def _register_policy_commands(sub, bench_sub) -> None:
    """The policy layer's subcommands: train, handoff, eval offline / closed-loop, bench policy."""
    from teleop.cli import nice_args, ray_args
    from twin.cli import render_mode_args

    from endolift.policy.config import VARIANTS
    from teleop.app import AUTOPILOTS
    from twin.cli import retraction_args

    AUTOPILOTS["policy"] = _policy_autopilot
    sub.choices["teleop"].add_argument("--checkpoint", help="--autopilot policy: policy folder (default: the "
                                                            "shipped policy's distilled student)")

    p = sub.add_parser("train", help="train the EndoLIFT policy on recorded sessions (base or conditioning stage)")
    p.add_argument("--data", required=True, action="append",
                   help="folder of session files (with frames); repeat it to train on several")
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
    p.add_argument("--stage", default="base", choices=["base", "condition"],
                   help="base imitation, or the instruction-conditioning stage (needs --init)")
    p.add_argument("--init", help="policy folder to start from (conditioning stage)")
    p.add_argument("--steps", type=int, default=3000, help="optimizer steps (updates)")
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=3e-4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--val-every", type=int, default=250)
    p.add_argument("--ckpt-every", type=int, default=250)
    p.add_argument("--condition-frames", type=int, default=1200, help="frames sampled for the conditioning stage")
    p.add_argument("--anchor-fraction", type=float, default=0.2, help="canonical-anchor mixture of conditioning")
    p.add_argument("--loader-workers", type=int, default=1)
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"],
                   help="auto (default): this process's GPU where torch sees CUDA (one per torchrun process, "
                        "over NCCL), else the CPU (gloo)")
    p.add_argument("--skip-failed", action="store_true",
                   help="leave out demonstrations whose episode failed (DAgger rounds stay)")
    p.add_argument("--counterfactual", action="store_true",
                   help="also train every frame that has steps/label_other (see relabel) under the other instruction")
    p.add_argument("--prior-fraction", type=float, default=0.0,
                   help="share of training samples whose latent is drawn from the prior, as at inference")
    p.add_argument("--train-language", action="store_true",
                   help="the random-init language model learns in full, not only its LoRA adapters (cpu preset)")
    p.add_argument("--mirror", action="store_true",
                   help="mirror training samples at random, left/right and up/down (frame, bends and actions)")
    p.add_argument("--color-jitter", action="store_true",
                   help="training frames under random gamma, white balance, contrast and brightness")
    _paraphrase_args(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=train_main)

    p = sub.add_parser("distill", help="a smaller action expert trained to reproduce a policy's chunks (the "
                                       "teacher's backbone kept), so a chunk fits in one control step on a CPU")
    p.add_argument("--teacher", required=True, help="policy folder to distil (a cpu-preset policy)")
    p.add_argument("--data", required=True, action="append",
                   help="folder of session files whose frames the teacher labels; repeat it for several")
    p.add_argument("--out", required=True, help="run folder: metrics.csv, metrics.png, policy/")
    p.add_argument("--width", type=int, default=64, help="the student expert's width (default 64)")
    p.add_argument("--depth", type=int, default=2, help="its blocks (default 2)")
    p.add_argument("--heads", type=int, default=2, help="its attention heads (default 2)")
    p.add_argument("--frames", type=int, default=8000, help="frames labelled, each under both instructions")
    p.add_argument("--steps", type=int, default=4000, help="optimizer steps")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--paraphrase-fraction", type=float, default=0.5,
                   help="share of labels under a training paraphrase instead of the canonical instruction")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=distill_main)

    p = sub.add_parser("relabel", help="counterfactual labels: replay sessions and store the demonstrator's action "
                                       "under the other axial mode at every state (steps/label_other)")
    p.add_argument("data", nargs="+", help="session files or folders")
    p.add_argument("--retraction", action="store_true",
                   help="instead: re-label every state's retraction (actual or counterfactual) with the demonstrator "
                        "as now configured, for a changed urgent retraction; the advance labels stay")
    retraction_args(p)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=relabel_main)

    p = sub.add_parser("handoff", help="main demo: operator -> EndoLIFT hand-off, triggered retraction, "
                                       "the ex-vivo table (session, video, timeline)")
    p.add_argument("--phantom", default="colon", help="colon, colon-wide, lung or stomach (default colon)")
    p.add_argument("--phantom-seed", type=int, default=0, help="seed of the procedural phantom")
    p.add_argument("--seed", type=int, default=0, help="reset seed (target, start pose) and supervisor noise")
    p.add_argument("--out", required=True, help="folder for handoff.h5, handoff.mp4, handoff_timeline.png, ...")
    p.add_argument("--checkpoint", help="policy folder (default: the shipped policy's distilled student, "
                                        "endolift/checkpoints/endolift-cpu-distilled)")
    p.add_argument("--variant", choices=VARIANTS, help="refuse a checkpoint of another variant")
    p.add_argument("--headless", action="store_true", help="no window (without it, the teleop window shows it live)")
    p.add_argument("--lockstep", action="store_true",
                   help="reproducible: inference inline with a fixed 2-step delay, no wall-clock pacing")
    p.add_argument("--max-s", type=float, default=100.0, help="scenario time limit (session seconds)")
    render_mode_args(p, realtime=True)
    p.add_argument("--no-video", action="store_true")
    p.add_argument("--json", action="store_true", help="print the report as one JSON object")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=handoff_main)

    p = sub.add_parser("dagger", help="DAgger: roll the policy out in the twin, label every visited state with the "
                                      "demonstrator's action, aggregate, fine-tune; per round a closed-loop result")
    p.add_argument("--phantom", default="colon", help="where to roll out (default colon: the seen domain)")
    p.add_argument("--phantom-seeds", default="0", help="comma-separated procedural phantom seeds, cycled")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--episodes-per-round", type=int, default=16)
    p.add_argument("--out", required=True, help="run folder: round_XX/ (sessions, policy, evaluation), dagger.json")
    p.add_argument("--init", required=True, help="policy folder to start from (trained on the demonstrations)")
    p.add_argument("--data", required=True, action="append", help="the demonstrations (repeatable)")
    p.add_argument("--finetune-steps", type=int, default=1000, help="optimizer steps per round")
    p.add_argument("--lr", type=float, default=1e-4, help="fine-tuning learning rate")
    p.add_argument("--beta0", type=float, default=0.5, help="round 1's share of demonstrator steps")
    p.add_argument("--beta-decay", type=float, default=0.5, help="beta_i = beta0 * decay^(i-1)")
    p.add_argument("--eval-trials", type=int, default=10, help="closed-loop trials per mode and round (0: none)")
    p.add_argument("--skip-failed", action="store_true", help="leave failed demonstrations out of the fine-tuning")
    p.add_argument("--counterfactual", action="store_true",
                   help="fine-tune each frame with counterfactual labels under both instructions (see relabel)")
    p.add_argument("--prior-fraction", type=float, default=0.0,
                   help="fine-tuning: share of samples whose latent is drawn from the prior (see train)")
    p.add_argument("--mirror", action="store_true", help="fine-tuning: mirrored samples (see train)")
    p.add_argument("--color-jitter", action="store_true", help="fine-tuning: colour-jittered frames (see train)")
    p.add_argument("--train-language", action="store_true",
                   help="fine-tuning: the random-init language model learns in full (see train)")
    p.add_argument("--label-memory", action="store_true",
                   help="the labelling demonstrator follows each rollout from its start (contact felt, recent "
                        "progress remembered), so states where the policy is stuck get its back-off")
    _paraphrase_args(p)
    retraction_args(p)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=dagger_main)

    p = sub.add_parser("eval", help="evaluate a policy (offline metrics on the test split)")
    ev = p.add_subparsers(dest="eval", required=True, metavar="WHAT")
    p = ev.add_parser("offline", help="paper metrics with 95%% episode-bootstrap intervals, and the diagnostics")
    p.add_argument("--checkpoint", help="policy folder (default: the shipped checkpoint)")
    p.add_argument("--data", required=True, help="folder of session files; its test split is evaluated")
    p.add_argument("--split", default="test", choices=["test", "all"],
                   help="the held-out test split, or every episode (a folder recorded with another seed)")
    p.add_argument("--bootstrap", type=int, default=1000)
    p.add_argument("--pools", type=int, default=1,
                   help="frozen 40-frame pools the instruction-following figures are averaged over")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=eval_offline_main)

    p = ev.add_parser("closed-loop", help="navigation and triggered-retraction trials per phantom: success with "
                                          "exact CIs, Fisher tests (--against), transition graphs")
    p.add_argument("--checkpoint", help="policy folder (default: the shipped checkpoint)")
    p.add_argument("--against", help="second policy folder to compare with (two-sided Fisher exact tests)")
    p.add_argument("--phantoms", default="colon,lung,stomach", help="comma-separated (default colon,lung,stomach)")
    p.add_argument("--trials", type=int, default=10, help="per phantom and mode (default 10)")
    p.add_argument("--seed", type=int, default=0, help="draws the trial starts and triggers")
    p.add_argument("--out", default="out/closed-loop", help="folder for trial sessions, graphs and the report")
    p.add_argument("--workers", type=int, default=2, help="trial processes (default 2, one per core)")
    p.add_argument("--render-px", type=int, default=128,
                   help="tip-camera render size for the policy's frames (default 128; 480: the full frame)")
    p.add_argument("--route-error-mm", type=float, default=0.0,
                   help="a route-cue policy's planned route misregistered by this much, in a direction drawn per trial")
    nice_args(p)
    ray_args(p, "trials (one task each)")
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=eval_closed_loop_main)

    p = bench_sub.add_parser("policy", help="chunk latency (prefix + 20 Euler steps) alone and beside the twin, "
                                            "and parameter counts")
    p.add_argument("--checkpoint", help="policy folder to time (default: the real-time loops' policy, the shipped "
                                        "one's distilled student)")
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--batch", type=int, default=2, choices=[1, 2],
                   help="instructions per chunk (the runtime plans 2: the active one and the standby)")
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the runtime's inference uses 1)")
    p.add_argument("--alone", action="store_true", help="skip the measurement with the twin running beside it")
    render_mode_args(p)
    p.add_argument("--json", action="store_true", help="accepted; the output is always JSON")
    p.set_defaults(func=bench_policy_main)


def build_parser() -> argparse.ArgumentParser:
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
    _register_policy_commands(sub, bench_sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    if not faulthandler.is_enabled():   # a crash in native code (PyBullet, Mesa, SDL) prints each thread's stack
        faulthandler.enable(sys.__stderr__)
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
