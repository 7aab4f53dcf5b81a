"""Would the route cue let a steering model trained on colon frames turn the right way
where the stomach's way on is out of view?

A probe, not the policy: the four-layer CNN of `probe_color_jitter.py` learns the
demonstrator's next bend (up/down, left/right; /150 units) on the forward-mode steps of
the colon demonstrations, mirrored at random, from the 64 px frame alone or from the
frame and the route cue (`twin.route`, from each frame's recorded tip pose). It is tested
on a held-out colon recording and on the demonstrator's own stomach drives (seeds 0-3),
per stretch of the stomach's path: the left/right bend's sign accuracy where
|bend| > 15 units, and the mean absolute error over the mean |bend| (predicting zero
gives 1.0).

    python3 scripts/probe_route_cue.py --data data/colon-v2 --heldout data/colon-heldout-ph4 --out out/probe
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np
import torch
from scipy.spatial.transform import Rotation
from torch import nn
from tqdm import tqdm

from endolift.training.frame_cache import cached_frames, resize_frame
from probe_color_jitter import SCALE, SIZE, BendNet
from twin.phantoms.registry import build_phantom
from twin.route import ROUTE_DIM, route_cue

STRETCHES_MM = (0, 150, 225, 260, 285, 1000)


def colon_steps(folder: str):
    """Forward-mode frames [N, 64, 64, 3], route cues [N, 3] and bends [N, 2] of a folder's
    sessions (each frame's cue from the pose after the step before it)."""
    xs, cs, ys = [], [], []
    for f in sorted(Path(folder).glob("*.h5")):
        frames = np.asarray(cached_frames(f, SIZE, progress=False))
        with h5py.File(f, "r") as h:
            ph = json.loads(h.attrs["phantom"])
            st = h["steps"]
            label = st["label"][:] if "label" in st else st["action"][:]
            forward, ep = st["mode"][:] == b"advance", st["episode_index"][:]
            pos, quat, targets = st["tip_pos"][:], st["tip_quat"][:], h["episodes/target"][:]
        phantom = build_phantom(ph["name"], ph["seed"], ph["params"] or None)
        keep = np.nonzero(forward[1:] & (ep[1:] == ep[:-1]))[0] + 1
        for e in np.unique(ep[keep]):
            rows = keep[ep[keep] == e]
            cs.append(route_cue(phantom.path_to(int(targets[e])), pos[rows - 1], quat[rows - 1]))
            xs.append(frames[rows])
            ys.append(label[rows, 1:])
    return np.concatenate(xs), np.concatenate(cs), np.concatenate(ys)


def stomach_steps(seeds):
    """The demonstrator's forward steps in the stomach: frame, cue, bend, path length (mm)."""
    from twin.episode import run_demonstrator_episode
    from twin.sim import make_twin

    xs, cs, ys, ss, last = [], [], [], [], {}

    def hook(obs, mode, status):
        if mode.name == "ADVANCE" and last:
            xs.append(resize_frame(last["rgb"], SIZE))
            cs.append(last["cue"])
            ys.append(obs.action[1:].copy())
            ss.append(status.path_s_mm)
        pos, rot = twin.tip_pose()
        last.update(rgb=obs.rgb, cue=route_cue(twin.paths[obs.target], pos, Rotation.from_matrix(rot).as_quat()))

    with make_twin("stomach") as twin:
        for seed in seeds:
            last.clear()
            run_demonstrator_episode(twin, seed, render=True, on_step=hook, retract=False)
    return np.stack(xs), np.stack(cs), np.stack(ys), np.array(ss)


class CueNet(nn.Module):
    """BendNet's convolutions, then a head on the image features and (or not) the cue."""

    def __init__(self, use_cue: bool):
        super().__init__()
        self.use_cue = use_cue
        self.features = BendNet().net[:-1]                     # up to the 64-wide hidden layer
        self.head = nn.Sequential(nn.Linear(64 + ROUTE_DIM, 64), nn.ReLU(), nn.Linear(64, 2))

    def forward(self, images_uint8, cue):
        h = self.features(images_uint8.float() / 255.0)
        return self.head(torch.cat([h, cue if self.use_cue else torch.zeros_like(cue)], 1))


def fit(x, c, y, use_cue: bool, steps: int) -> CueNet:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net = CueNet(use_cue)
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    images, cues = torch.from_numpy(x).permute(0, 3, 1, 2).contiguous(), torch.from_numpy(c)
    targets = torch.from_numpy(y / SCALE).float()
    for _ in tqdm(range(steps), desc="probe " + ("frame + cue" if use_cue else "frame"), leave=False):
        b = torch.from_numpy(rng.integers(0, len(x), 64))
        im, cue, target = images[b], cues[b].clone(), targets[b]
        if rng.random() < 0.5:            # mirrored both ways: the bends and the cue's x and y flip
            im, target = im.flip(2, 3), -target
            cue[:, :2] *= -1
        loss = nn.functional.smooth_l1_loss(net(im, cue), target, beta=0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval()


def score(net: CueNet, x, c, y, mask=None) -> dict:
    with torch.no_grad():
        pred = torch.cat([net(torch.from_numpy(x[i:i + 512]).permute(0, 3, 1, 2), torch.from_numpy(c[i:i + 512]))
                          for i in range(0, len(x), 512)]).numpy()
    y = y / SCALE
    if mask is not None:
        pred, y = pred[mask], y[mask]
    big = np.abs(y[:, 1]) > 0.1
    return {"lr_sign_accuracy": round(float((np.sign(pred[big, 1]) == np.sign(y[big, 1])).mean()), 3),
            "turns": int(big.sum()), "mae_over_mean_abs": round(float(np.abs(pred - y).mean() / np.abs(y).mean()), 3)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="colon demonstrations (training)")
    p.add_argument("--heldout", required=True, help="a colon recording no training saw")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=1500)
    args = p.parse_args()
    torch.set_num_threads(1)
    train, heldout = colon_steps(args.data), colon_steps(args.heldout)
    x, c, y, s = stomach_steps(range(4))
    report = {}
    for name, use_cue in (("frame", False), ("frame_and_route_cue", True)):
        net = fit(*train, use_cue, args.steps)
        r = report[name] = {"colon_heldout": score(net, *heldout), "stomach": score(net, x, c, y)}
        for a, b in zip(STRETCHES_MM[:-1], STRETCHES_MM[1:]):
            r[f"stomach {a}-{b} mm"] = score(net, x, c, y, (s >= a) & (s < b))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "probe_route_cue.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
