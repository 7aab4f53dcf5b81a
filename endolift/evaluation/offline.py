"""Offline evaluation on the held-out test split (paper, "Policy-Level Evaluation" and
"Mode-Interface and Instruction-Generalization Evaluation").

Per valid frame-chunk-step pair (after the horizon mask) the predicted and target
axial actions are classed advance / hold / retract with a hold band of |a_fwd| <=
HOLD (normalized; 0.1 = 6 motor units = 0.3 mm per step). Metrics:
  nav_direction_accuracy   three-way accuracy on forward-mode frames
  retraction_precision / recall / f1   on the retract decision, all pairs
  critical_advance_rate    true-retract target steps (retracting targets of retraction-mode
                           frames) predicted as advance
  forward_mae, bending_mae normalized units
each with a 95 % episode-bootstrap interval. Diagnostics: instruction swap (image and
state fixed), image shuffle, and the frozen 40-frame pool (20 advance-scene, 20
retraction-scene frames, fixed state and noise seed): IFA, canonical paired flip and
separation under the canonical anchors (or the literal bit for ModeFlag), and IFA on
the 44 held-out commands, on a second, fresh set of 44 (paraphrases.HELD_OUT_FRESH) and on
the selection set training settings are chosen on (paraphrases.HELD_OUT_DEV).

Also the paper's figures beside those: overall and moving-only three-way accuracy (the
ModeFlag figure: hold steps are most pairs), the swap shift in raw motor units with a
95 % frame-bootstrap interval, the image-shuffle bending MAE on forward frames, the
seen-canonical IFA (the mean over the three seen forward forms, each paired with
`urgent retraction`), the multi-instruction flip (pool frames on which every seen and
held-out string moves the way its intent asks) and, for a router in front of a policy
(`endolift.baselines.routers`), the router's own intent accuracy.

Any policy of the one interface (`endolift.policy.interface`) is evaluated through its
`predict`, each frame with its own noise seed; a policy without a language interface
(`inputs.instruction` "mode": ModeFlag's literal bit; "none": DINOv2 + MLP) gets N/A,
not zero, in the language figures."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from endolift.errors import PolicyError
from endolift.training.data import LoaderConfig, SessionDataset
from endolift.policy.proprio import PROPRIO_DIM
from endolift.policy.paraphrases import HELD_OUT, HELD_OUT_DEV, HELD_OUT_FRESH
from teleop.instructions import BASE_FORWARD_FRAMES, FORWARD_NAVIGATION, URGENT_RETRACTION, mode_of
from twin.mode import Mode
from twin.route import ROUTE_DIM
from twin.flags import option

HOLD = 0.1
NA = "N/A (no language interface)"
SEEN_FORWARD = tuple(BASE_FORWARD_FRAMES)     # the three seen forward forms of the seen-canonical IFA


@dataclass(frozen=True)
class EvalConfig:
    batch_size: int = 32
    bootstrap: int = option(1000, "episode-bootstrap resamples of the 95% intervals")
    seed: int = 0
    swap_frames: int = option(256, "frames of the instruction-swap and image-shuffle diagnostics")
    pool_per_mode: int = option(20, "frames per mode of the frozen instruction-following pool (the paper: 20)")
    pools: int = option(1, "frozen 40-frame pools the instruction-following figures are averaged over")
    heldout_sets: str = option("all", "held-out command sets of the pool: the paper's 44 commands, or also the "
                                      "fresh set and the selection set", choices=["paper", "all"])
    split: str = option("test", "the held-out test split, or every episode (a folder recorded with another seed)",
                        choices=["test", "all"])

    def __post_init__(self):
        if self.pools < 1:
            raise PolicyError(f"--pools must be at least 1, got {self.pools}")


def classes(a_fwd: np.ndarray) -> np.ndarray:
    """-1 advance, 0 hold, +1 retract (a_fwd < 0 advances)."""
    return np.where(a_fwd < -HOLD, -1, np.where(a_fwd > HOLD, 1, 0))


def _predict(policy, images, instructions, states, seeds) -> np.ndarray:
    """[N, H, 3] normalized chunks through the policy's `predict`, one noise seed per frame;
    the loader's state rows are the normalized previous action, then proprio and route."""
    inputs = policy.inputs
    rgb = np.stack([im.numpy().transpose(1, 2, 0) for im in images])
    st = np.stack([x.numpy() for x in states]).astype(np.float64)
    extra = {}
    k = 3
    if inputs.proprio:
        extra["proprio"], k = st[:, k:k + PROPRIO_DIM], k + PROPRIO_DIM
    if inputs.route:
        extra["route"] = st[:, k:k + ROUTE_DIM]
    prev = st[:, :3] * np.asarray(inputs.action_scale, dtype=np.float64)
    return policy.predict(rgb, list(instructions), prev, seed=[int(x) for x in seeds], **extra).normalized


def _batched(policy, images, instructions, states, seeds, batch) -> np.ndarray:
    return np.concatenate([_predict(policy, images[k:k + batch], instructions[k:k + batch], states[k:k + batch],
                                    seeds[k:k + batch]) for k in range(0, len(images), batch)])


def _counts(pred: np.ndarray, target: np.ndarray, mask: np.ndarray, forward_frame: np.ndarray) -> dict:
    """Sufficient statistics of one episode's pairs (summed across episodes for the metrics).
    True-retract target steps are the retracting targets of retraction-mode frames: the
    demonstrator's own back-offs during navigation (forward mode) count towards navigation
    direction accuracy, not towards the critical advance rate."""
    p, t = classes(pred[..., 0])[mask], classes(target[..., 0])[mask]
    fwd = np.broadcast_to(forward_frame[:, None], mask.shape)[mask]
    err = np.abs(pred - target)[mask]
    urgent = (t == 1) & ~fwd
    moving = t != 0
    return {"nav_n": int(fwd.sum()), "nav_ok": int((p[fwd] == t[fwd]).sum()), "all_ok": int((p == t).sum()),
            "moving_n": int(moving.sum()), "moving_ok": int((p[moving] == t[moving]).sum()),
            "tp": int(((p == 1) & (t == 1)).sum()), "fp": int(((p == 1) & (t != 1)).sum()),
            "fn": int(((p != 1) & (t == 1)).sum()), "crit": int((urgent & (p == -1)).sum()),
            "true_retract": int(urgent.sum()), "crit_all": int(((t == 1) & (p == -1)).sum()),
            "retract_all": int((t == 1).sum()), "pairs": int(mask.sum()),
            "fwd_err": float(err[:, 0].sum()), "bend_err": float(err[:, 1:].sum()),
            "bend_err_fwd": float(err[fwd][:, 1:].sum())}


def _metrics(c: dict) -> dict:
    prec = c["tp"] / max(c["tp"] + c["fp"], 1)
    rec = c["tp"] / max(c["tp"] + c["fn"], 1)
    return {"nav_direction_accuracy": c["nav_ok"] / max(c["nav_n"], 1),
            "overall_direction_accuracy": c["all_ok"] / max(c["pairs"], 1),
            "moving_only_accuracy": c["moving_ok"] / max(c["moving_n"], 1), "retraction_precision": prec,
            "retraction_recall": rec, "retraction_f1": 2 * prec * rec / max(prec + rec, 1e-12),
            "critical_advance_rate": c["crit"] / max(c["true_retract"], 1),
            "critical_advance_rate_incl_navigation_backoffs": c["crit_all"] / max(c["retract_all"], 1),
            "forward_mae": c["fwd_err"] / max(c["pairs"], 1), "bending_mae": c["bend_err"] / max(2 * c["pairs"], 1)}


def _sum(counts: list[dict]) -> dict:
    return {k: sum(c[k] for c in counts) for k in counts[0]}


def evaluate(policy, data: str, cfg: EvalConfig = EvalConfig(), progress: bool = False) -> dict:
    inputs = policy.inputs
    loader_cfg = LoaderConfig(horizon=inputs.horizon, image_size=inputs.image_size,
                              action_scale=inputs.action_scale, proprio=inputs.proprio, route=inputs.route)
    test = SessionDataset(data, cfg.split, loader_cfg)
    if len(test) == 0:
        raise PolicyError(f"{data} has no {cfg.split} episodes (the 90/5/5 split needs at least 3 episodes)")
    samples = [test[i] for i in tqdm(range(len(test)), desc=f"loading the {cfg.split} split", disable=not progress)]
    images = [s["image"] for s in samples]
    states = [s["state"] for s in samples]
    instr = [s["instruction"] for s in samples]
    target = np.stack([s["actions"].numpy() for s in samples])
    mask = np.stack([s["action_mask"].numpy() for s in samples])
    episode = np.array([s["episode"] for s in samples])
    forward = np.array([mode_of(t) == Mode.ADVANCE for t in instr])
    seeds = np.arange(len(samples)) + cfg.seed * 1_000_000
    pred = _batched(policy, images, instr, states, seeds, cfg.batch_size)

    per_episode = [_counts(pred[episode == e], target[episode == e], mask[episode == e], forward[episode == e])
                   for e in sorted(set(episode))]
    point = _metrics(_sum(per_episode))
    rng = np.random.default_rng(cfg.seed)
    boots = [_metrics(_sum([per_episode[i] for i in rng.integers(len(per_episode), size=len(per_episode))]))
             for _ in range(cfg.bootstrap)]
    result = {k: v for k, v in point.items()}
    result["ci95"] = {k: [float(np.percentile([b[k] for b in boots], 2.5)),
                          float(np.percentile([b[k] for b in boots], 97.5))] for k in point}
    result.update({"test_episodes": len(per_episode), "test_frames": len(samples),
                   "valid_pairs": int(mask.sum()), "forward_pairs": int(mask[forward].sum()),
                   "true_retract_steps": int(_sum(per_episode)["true_retract"]), "hold_threshold": HOLD,
                   "method": getattr(policy, "name", type(policy).__name__),
                   "variant": getattr(getattr(policy, "cfg", None), "variant", None)})

    # instruction swap and image shuffle, on a fixed subset of frames
    pick = np.random.default_rng(cfg.seed + 1).choice(len(samples), size=min(cfg.swap_frames, len(samples)),
                                                      replace=False)
    sub_img, sub_st = [images[i] for i in pick], [states[i] for i in pick]
    sub_seed = seeds[pick]
    if policy.inputs.instruction != "none":      # ModeFlag swaps its bit
        anchors = {name: _batched(policy, sub_img, [name] * len(pick), sub_st, sub_seed, cfg.batch_size)[..., 0].mean(1)
                   for name in (FORWARD_NAVIGATION, URGENT_RETRACTION)}
        result["instruction_swap"] = swap_figures(anchors[FORWARD_NAVIGATION], anchors[URGENT_RETRACTION],
                                                  policy.inputs.action_scale[0], cfg)
    else:
        result["instruction_swap"] = NA
    perm = np.random.default_rng(cfg.seed + 2).permutation(len(pick))
    shuffled = _batched(policy, [sub_img[k] for k in perm], [instr[i] for i in pick], sub_st, sub_seed,
                        cfg.batch_size)
    sub_mask, sub_target = mask[pick], target[pick]
    shuf = _counts(shuffled, sub_target, sub_mask, forward[pick])
    kept = _counts(pred[pick], sub_target, sub_mask, forward[pick])
    result["image_shuffle"] = {"bending_mae": _metrics(shuf)["bending_mae"],
                               "bending_mae_unshuffled": _metrics(kept)["bending_mae"],
                               "bending_mae_forward": shuf["bend_err_fwd"] / max(2 * shuf["nav_n"], 1),
                               "bending_mae_forward_unshuffled": kept["bend_err_fwd"] / max(2 * kept["nav_n"], 1),
                               "nav_direction_accuracy": _metrics(shuf)["nav_direction_accuracy"]}
    result["pool"] = frozen_pool(policy, images, states, forward, cfg)
    result["canonical_ifa"] = result["pool"]["canonical_ifa"]
    if hasattr(policy, "route"):
        result["router_intent_accuracy"] = router_accuracy(policy)
    return result


def swap_figures(f: np.ndarray, r: np.ndarray, fwd_scale: float, cfg: EvalConfig) -> dict:
    """The instruction swap on frames with image and state fixed: mean retract-minus-forward
    axial output (normalized, and in raw motor units with a 95 % frame-bootstrap interval)."""
    d = (r - f) * fwd_scale
    rng = np.random.default_rng(cfg.seed + 4)
    boots = [d[rng.integers(len(d), size=len(d))].mean() for _ in range(cfg.bootstrap)]
    return {"shift": float((r - f).mean()), "shift_motor_units": float(d.mean()),
            "shift_motor_units_ci95": [float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))],
            "correct_sign_fraction": float(((f < 0).mean() + (r > 0).mean()) / 2),
            "flip_fraction": float(((f < 0) & (r > 0)).mean()), "frames": len(f)}


def router_accuracy(router) -> dict:
    """A router's own intent accuracy on the held-out commands, per category and over all."""
    out, hits, total = {}, 0, 0
    for cat, commands in HELD_OUT.items():
        bits = router.route([t for t, _ in commands])
        ok = int(sum(b == (intent == "retract") for b, (_, intent) in zip(bits, commands)))
        out[cat], hits, total = ok / len(commands), hits + ok, total + len(commands)
    out["all_unseen"] = hits / total
    return out


def _heldout(mean_fwd, n: int, commands_by_category: dict) -> dict:
    """Per category and over all: the share of (command, frame) pairs whose axial mean has its intent's sign."""
    held, hits, total = {}, 0, 0
    for cat, commands in commands_by_category.items():
        ok = 0
        for text, intent in commands:
            m = mean_fwd([text] * n)
            ok += int(((m > 0) if intent == "retract" else (m < 0)).sum())
        held[cat] = ok / (n * len(commands))
        hits, total = hits + ok, total + n * len(commands)
    held["all_unseen"] = hits / total
    return held


def frozen_pool(policy, images, states, forward, cfg: EvalConfig) -> dict:
    """IFA, canonical paired flip and separation on 20 + 20 frozen frames, and IFA on the
    held-out commands (text variants only); with `cfg.pools` > 1, the mean over that many
    pools (pool k drawn with seed + 3 + k: pool 0 is the single pool's), since one pool
    of 40 frames moves the held-out figures by about 0.04 (docs/experiments.md)."""
    pools = [_one_pool(policy, images, states, forward, cfg, k) for k in range(cfg.pools)]
    out = dict(pools[0])
    out["frames"] = sum(q["frames"] for q in pools)
    out["pools"] = cfg.pools
    for key, value in pools[0].items():
        if isinstance(value, float):
            out[key] = float(np.mean([q[key] for q in pools]))
        elif isinstance(value, dict):
            out[key] = {c: float(np.mean([q[key][c] for q in pools])) for c in value}
    return out


def _one_pool(policy, images, states, forward, cfg: EvalConfig, k: int) -> dict:
    rng = np.random.default_rng(cfg.seed + 3 + k)
    adv = rng.choice(np.flatnonzero(forward), size=min(cfg.pool_per_mode, int(forward.sum())), replace=False)
    ret = rng.choice(np.flatnonzero(~forward), size=min(cfg.pool_per_mode, int((~forward).sum())), replace=False)
    idx = np.concatenate([adv, ret])
    img, st = [images[i] for i in idx], [states[i] for i in idx]
    seeds = 7_000 + np.arange(len(idx))

    cache: dict[str, np.ndarray] = {}

    def mean_fwd(commands: list[str]) -> np.ndarray:
        # every call asks one command for all frames; a router's policy sees only its canonical string
        key = policy.canonical(commands[:1])[0] if hasattr(policy, "canonical") else commands[0]
        if key not in cache:
            cache[key] = _batched(policy, img, commands, st, seeds, cfg.batch_size)[..., 0].mean(1)
        return cache[key]

    n = len(idx)
    reads = policy.inputs.instruction
    if reads == "none":                  # reads no mode at all (DINOv2 + MLP)
        return {"frames": n, "canonical_ifa": NA, "canonical_paired_flip": NA, "separation": NA,
                "seen_canonical_ifa": NA, "interface": "none", "heldout_ifa": NA, "heldout_fresh_ifa": NA,
                "heldout_dev_ifa": NA, "multi_instruction_flip": NA}
    f, r = mean_fwd([FORWARD_NAVIGATION] * n), mean_fwd([URGENT_RETRACTION] * n)
    out = {"frames": n, "canonical_ifa": float(((f < 0).sum() + (r > 0).sum()) / (2 * n)),
           "canonical_paired_flip": float(((f < 0) & (r > 0)).mean()), "separation": float((r - f).mean()),
           "interface": "canonical text" if reads == "text" else "literal bit"}
    if reads != "text":
        for key in ("heldout_ifa", "heldout_fresh_ifa", "heldout_dev_ifa", "seen_canonical_ifa",
                    "multi_instruction_flip"):
            out[key] = NA
        return out
    out["seen_canonical_ifa"] = float(np.mean([((mean_fwd([text] * n) < 0).sum() + (r > 0).sum()) / (2 * n)
                                               for text in SEEN_FORWARD]))
    out["heldout_ifa"] = _heldout(mean_fwd, n, HELD_OUT)
    if cfg.heldout_sets == "all":
        out["heldout_fresh_ifa"] = _heldout(mean_fwd, n, HELD_OUT_FRESH)
        out["heldout_dev_ifa"] = _heldout(mean_fwd, n, HELD_OUT_DEV)
    pool = [(t, False) for t in SEEN_FORWARD + (FORWARD_NAVIGATION,)] + [(URGENT_RETRACTION, True)] + [
        (t, intent == "retract") for commands in HELD_OUT.values() for t, intent in commands]
    ok = np.ones(n, dtype=bool)
    for text, retract in pool:
        m = mean_fwd([text] * n)
        ok &= (m > 0) if retract else (m < 0)
    out["multi_instruction_flip"] = float(ok.mean())
    return out
