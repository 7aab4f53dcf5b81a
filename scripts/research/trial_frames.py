"""What the tip camera showed at chosen steps of a recorded session (a closed-loop trial,
a DAgger rollout), with what was done there and what the demonstrator would have done.

Each step's twin state is restored from the session and the frame rendered again; the
tile gives the path length, the achieved left/right bend, the executed left/right
command and the demonstrator's label for that state (`demonstrator_label`, as DAgger
labels it) under the step's mode (PNG, one row).

    python3 scripts/research/trial_frames.py out/closed-loop/shipped/stomach_navigation_00.h5 \\
        --steps 110,140,170,200 --out docs/img/stomach_trial_turn.png
"""

from __future__ import annotations

import argparse
import json

import cv2
import h5py
import numpy as np


def main() -> None:
    from twin.demonstrator import demonstrator_label
    from twin.sim import make_twin
    from twin.mode import Mode

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("session", help="a session file (.h5) with twin states")
    p.add_argument("--steps", required=True, help="comma-separated step indices")
    p.add_argument("--out", required=True, help="the figure, PNG")
    args = p.parse_args()
    with h5py.File(args.session, "r") as f:
        phantom = json.loads(f.attrs["phantom"])
        states, executed = f["steps/state"][:], f["steps/executed_action"][:]
        modes, tip, bend = f["steps/mode"][:], f["steps/tip_pos"][:], f["steps/bend"][:]
        target = f["episodes/target"][:][f["steps/episode_index"][:]]     # each step's episode's target
    steps = [int(k) for k in args.steps.split(",")]
    if max(steps) >= len(states):
        raise SystemExit(f"{args.session} has {len(states)} steps; step {max(steps)} does not exist")
    tiles = []
    with make_twin(phantom["name"], phantom_seed=phantom["seed"], phantom_params=phantom["params"] or None) as twin:
        for k in steps:
            obs = twin.set_state(states[k], step=k)
            label = demonstrator_label(twin, obs, Mode(modes[k].decode()))
            row = {"step": k, "path_mm": round(float(twin.phantom.path_to(int(target[k])).project(tip[k])[0] * 1e3), 1),
                   "lr_bend_deg": round(float(bend[k][1]), 1), "executed_lr": round(float(executed[k][2]), 1),
                   "demonstrator_lr": round(float(label[2]), 1)}
            tile = cv2.cvtColor(cv2.resize(twin.render_frame(), (240, 240), interpolation=cv2.INTER_AREA),
                                cv2.COLOR_RGB2BGR)
            lines = (f"step {k}, {row['path_mm']:.0f} mm along", f"L/R bend {row['lr_bend_deg']:+.0f} deg",
                     f"executed a_lr {row['executed_lr']:+.0f}", f"demonstrator a_lr {row['demonstrator_lr']:+.0f}")
            tile[:4 + 18 * len(lines)] //= 3      # a dark band under the text, readable on any mucosa
            for i, text in enumerate(lines):
                cv2.putText(tile, text, (6, 16 + 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.48, (255, 255, 255), 1, cv2.LINE_AA)
            tiles.append(tile)
            print(json.dumps(row))
    cv2.imwrite(args.out, np.hstack(tiles))


if __name__ == "__main__":
    main()
