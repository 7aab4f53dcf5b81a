"""What the tip camera shows, and what the policy reads, where the stomach's path turns
into the antrum.

The demonstrator drives one stomach navigation (its steering knows the path). Written:
- a row of its 480 px frames where the tip passes given points along the path, each
  labelled with the path length and the achieved left/right bend (PNG);
- with `--json`, the policy's (`--checkpoint`, default the shipped one) left/right
  output on every forward step of the drive, from the same frame, previous action and
  proprioception, under the instruction the control loop sends (forward navigation),
  per stretch of the path, against the demonstrator's action; and again with the bend entries of the state (previous action, achieved and commanded
  bend) zeroed and mirrored, the frame unchanged: where the output follows the state
  rather than the frame, mirroring the state flips it (JSON);
- per stretch, how often the demonstrator's left/right action has the sign of what the
  view shows: the deepest opening of its ray sighting without the route's preference,
  and the darkest part of the rendered frame, and how far the view reaches there (the
  farthest wall in the frame, least and most over the stretch; JSON, always). `--phantom colon` gives
  the same for the colon, where the path is always in view (a reference).

    python3 scripts/research/probe_stomach_turn.py --out docs/img/stomach_j_turn.png --json out/stomach_turn.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from endolift.policy.proprio import LR_INDICES, UD_INDICES, proprio_vector
from teleop.instructions import FORWARD_NAVIGATION
from twin.route import route_cue

STRETCHES_MM = (0, 150, 225, 260, 285, 1000)


def drive(seed: int, phantom: str = "stomach", max_steps: int = 1500):
    """The demonstrator's forward steps: path length, the frame it acted on, the previous
    action, proprioception, its action, achieved left/right bend, and the left/right
    angle (deg, right positive) of the view's deepest opening (route ignored) and of the
    frame's darkest part."""
    from twin.episode import run_demonstrator_episode
    from twin.sim import make_twin

    rows, last = [], {}

    def hook(obs, mode, status):
        if mode.name == "ADVANCE" and last:
            rows.append((status.path_s_mm, last["rgb"], last["prev"], last["proprio"], obs.action.copy(),
                         float(obs.bend_deg[1]), last["deepest_lr"], last["darkest_lr"], last["route"], last["far_mm"]))
        depth = twin.camera.render(*twin.tip_pose())[1]          # the same pose as obs.rgb
        last.update(rgb=obs.rgb, prev=obs.action.copy(), proprio=proprio_vector(obs.depth_mm, obs.bend_deg, obs.motors),
                    far_mm=float(depth[np.isfinite(depth)].max() * 1e3),
                    deepest_lr=float(twin.sight_lumen(None).error_deg[1]), darkest_lr=_darkest_lr(obs.rgb),
                    route=route_cue(twin.paths[obs.target], obs.tip_pos_m, obs.tip_quat_xyzw))

    with make_twin(phantom) as twin:
        result = run_demonstrator_episode(twin, seed, max_steps=max_steps, render=True, on_step=hook,
                                          retract=False)
    return result, rows


def _darkest_lr(rgb: np.ndarray, fraction: float = 0.05) -> float:
    """Horizontal offset of the frame's darkest `fraction` of pixels (after a blur, so
    that vessels do not count), as a share of the half-width: right positive."""
    grey = cv2.GaussianBlur(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32), (0, 0), rgb.shape[1] / 40)
    dark = grey <= np.quantile(grey, fraction)
    xs = np.nonzero(dark)[1]
    return float(xs.mean() / (rgb.shape[1] / 2) - 1.0)


def view_agreement(rows) -> dict:
    """Per stretch: the share of the demonstrator's clear turns (|a_lr| > 15 units) that go
    the way the view shows, by the ray sighting's deepest opening and by the darkest part
    of the frame."""
    s = np.array([r[0] for r in rows])
    demo = np.array([r[4][2] for r in rows])
    deepest, darkest = np.array([r[6] for r in rows]), np.array([r[7] for r in rows])
    far = np.array([r[9] for r in rows])
    report = {}
    for a, b in zip(STRETCHES_MM[:-1], STRETCHES_MM[1:]):
        m = (s >= a) & (s < b) & (np.abs(demo) > 15)
        if m.any():
            inside = (s >= a) & (s < b)
            report[f"{a}-{b} mm"] = {"turns": int(m.sum()),
                                     "deepest_opening": round(float((np.sign(deepest[m]) == np.sign(demo[m])).mean()), 2),
                                     "darkest_part": round(float((np.sign(darkest[m]) == np.sign(demo[m])).mean()), 2),
                                     # how far the view reaches: the farthest wall in the frame, mm
                                     "farthest_wall_mm": [round(float(np.min(far[inside]))),
                                                          round(float(np.max(far[inside])))]}
    return report


def figure(rows, marks: list[float], path: str) -> list[dict]:
    tiles, shots = [], []
    for mark in marks:
        hit = next((r for r in rows if r[0] >= mark), None)
        if hit is None:
            break
        s, rgb, lr = hit[0], hit[1], hit[5]
        tile = cv2.cvtColor(cv2.resize(rgb, (240, 240), interpolation=cv2.INTER_AREA), cv2.COLOR_RGB2BGR)
        for colour, width in (((0, 0, 0), 3), ((255, 255, 255), 1)):
            for text, y in ((f"{s:.0f} mm", 20), (f"L/R bend {lr:+.0f} deg", 232)):
                cv2.putText(tile, text, (6, y), cv2.FONT_HERSHEY_SIMPLEX, 0.55, colour, width, cv2.LINE_AA)
        tiles.append(tile)
        shots.append({"path_s_mm": round(s, 1), "lr_bend_deg": round(lr, 1)})
    cv2.imwrite(path, np.hstack(tiles))
    return shots


def policy_probe(rows, checkpoint: str | None) -> dict:
    from endolift.policy.policy import Policy

    policy = Policy.load(checkpoint) if checkpoint else Policy.shipped()
    s = np.array([r[0] for r in rows])
    images, prev, proprio, demo, route = (np.stack([r[k] for r in rows]) for k in (1, 2, 3, 4, 8))
    bend = list(UD_INDICES) + list(LR_INDICES)
    states = {"as_is": (prev, proprio), "bend_state_zeroed": (prev * [1, 0, 0], _set(proprio, bend, 0.0)),
              "bend_state_mirrored": (prev * [1, -1, -1], _set(proprio, bend, -1.0))}
    outputs = {}
    for name, (p, q) in states.items():
        lr = []
        for i in tqdm(range(0, len(rows), 32), desc=f"policy, state {name}"):
            chunk = policy.predict(images[i:i + 32], FORWARD_NAVIGATION, p[i:i + 32], seed=i, proprio=q[i:i + 32],
                                   route=route[i:i + 32] if policy.cfg.route else None)
            lr.append(chunk.motor[:, :5, 2].mean(axis=1))      # the first quarter-second of each plan
        outputs[name] = np.concatenate(lr)
    report = {}
    for a, b in zip(STRETCHES_MM[:-1], STRETCHES_MM[1:]):
        m = (s >= a) & (s < b)
        if not m.any():
            continue
        big = m & (np.abs(demo[:, 2]) > 15)
        cell = {"steps": int(m.sum()), "demonstrator_lr_units": round(float(demo[m, 2].mean()), 1)}
        for name, lr in outputs.items():
            cell[f"{name}_lr_units"] = round(float(lr[m].mean()), 1)
            cell[f"{name}_sign_agreement"] = round(float((np.sign(lr[big]) == np.sign(demo[big, 2])).mean()), 2)
        report[f"{a}-{b} mm"] = cell
    return report


def _set(proprio: np.ndarray, idx: list[int], factor: float) -> np.ndarray:
    out = proprio.copy()
    out[:, idx] *= factor
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seed", type=int, default=1826701615, help="start pose seed (closed-loop stomach trial 0)")
    p.add_argument("--at-mm", default="200,225,250,270,285,300", help="path lengths the figure shows, mm")
    p.add_argument("--out", required=True, help="the figure, PNG")
    p.add_argument("--json", help="the policy probe's report (omit: figure only)")
    p.add_argument("--checkpoint", help="policy folder (default: the shipped checkpoint)")
    p.add_argument("--phantom", default="stomach", help="stomach (default) or colon for a reference")
    p.add_argument("--max-steps", type=int, default=1500, help="the drive's limit (control steps)")
    args = p.parse_args()
    result, rows = drive(args.seed, args.phantom, args.max_steps)
    report = {"reached_target": result.reached_target,
              "figure": figure(rows, [float(v) for v in args.at_mm.split(",")], args.out),
              "view_agreement": view_agreement(rows)}
    if args.json:
        report["policy"] = policy_probe(rows, args.checkpoint)
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
