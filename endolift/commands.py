"""The policy layer's subcommands: `train`, `eval offline` and `bench policy`. Each is a
`main(args)`; the loops live in library modules."""

from __future__ import annotations

import json
import shlex


def train_main(args) -> int:
    from endolift.config import preset
    from endolift.training import TrainConfig, train

    cfg = TrainConfig(data=args.data, out=args.out, steps=args.steps, batch_size=args.batch_size, lr=args.lr,
                      seed=args.seed, stage=args.stage, val_every=args.val_every, ckpt_every=args.ckpt_every,
                      condition_frames=args.condition_frames, anchor_fraction=args.anchor_fraction,
                      loader_workers=args.loader_workers)
    model_cfg = preset(args.preset, args.variant, weights=args.weights)
    if args.stage == "condition" and not args.init:
        from endolift.errors import PolicyError
        raise PolicyError("--stage condition needs --init POLICY_DIR (the base-trained policy)")
    command = "endolift-twin " + shlex.join(args.argv)      # stored in the policy's metadata
    folder = train(model_cfg, cfg, init=args.init, progress=not args.quiet, command=command)
    print(json.dumps({"policy": str(folder), "metrics": f"{args.out}/metrics.csv", "plot": f"{args.out}/metrics.png"}))
    return 0


def _policy(path):
    from endolift.policy import Policy

    return Policy.load(path) if path else Policy.shipped()


def eval_offline_main(args) -> int:
    from endolift.evaluation import EvalConfig, evaluate

    policy = _policy(args.checkpoint)
    result = evaluate(policy, args.data, EvalConfig(bootstrap=args.bootstrap), progress=not args.quiet)
    result["checkpoint"] = args.checkpoint or "shipped"
    print(json.dumps(result) if args.json else json.dumps(result, indent=2, ensure_ascii=False))
    return 0


def bench_policy_main(args) -> int:
    from endolift.bench import bench_policy

    print(json.dumps(bench_policy(args.checkpoint, args.runs)))
    return 0


def register(sub, bench_sub) -> None:
    from endolift.config import VARIANTS

    p = sub.add_parser("train", help="train the EndoLIFT policy on recorded sessions (base or conditioning stage)")
    p.add_argument("--data", required=True, help="folder of session files (with frames)")
    p.add_argument("--out", required=True, help="run folder: checkpoints, metrics.csv, metrics.png, policy/")
    p.add_argument("--preset", default="cpu", choices=["cpu", "paper", "dummy"])
    p.add_argument("--variant", default="endolift", choices=VARIANTS)
    p.add_argument("--weights", help="paper preset: local folder (or HF cache id) of PaliGemma 2 weights")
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
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=train_main)

    p = sub.add_parser("eval", help="evaluate a policy (offline metrics on the test split)")
    ev = p.add_subparsers(dest="eval", required=True, metavar="WHAT")
    p = ev.add_parser("offline", help="paper metrics with 95%% episode-bootstrap intervals, and the diagnostics")
    p.add_argument("--checkpoint", help="policy folder (default: the shipped checkpoint)")
    p.add_argument("--data", required=True, help="folder of session files; its test split is evaluated")
    p.add_argument("--bootstrap", type=int, default=1000)
    p.add_argument("--json", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=eval_offline_main)

    p = bench_sub.add_parser("policy", help="chunk latency (prefix + 20 Euler steps, batch 1) and parameter counts")
    p.add_argument("--checkpoint", help="policy folder to time (default: the shipped checkpoint, else a fresh cpu preset)")
    p.add_argument("--runs", type=int, default=50)
    p.add_argument("--json", action="store_true", help="accepted; the output is always JSON")
    p.set_defaults(func=bench_policy_main)
