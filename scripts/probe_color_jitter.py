"""Does colour jitter help a steering model trained on colon frames read the unseen organs?

A probe, not the policy: a four-layer CNN learns the demonstrator's next bend (up/down,
left/right; /150 units) from the 64 px frame, on the forward-mode steps of the colon
demonstrations, with and without `endolift.training.color_jitter` (and mirrored at
random, as `train --mirror`). It is tested on a held-out colon recording and on the
demonstrator's own forward steps in the stomach and the lung (drawn here, seeds 0-3 and
0-5). Reported per test set: the bend's sign accuracy where |bend| > 15 units, and the
mean absolute error over the mean |bend| (predicting zero gives 1.0).

    python3 scripts/probe_color_jitter.py --data data/colon-v2 --heldout data/colon-heldout-ph4 --out out/probe
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import h5py
import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from endolift.training.color_jitter import ColorJitterConfig, jitter_image
from endolift.training.frame_cache import cached_frames, resize_frame

SIZE, SCALE = 64, 150.0


def colon_steps(folder: str) -> tuple[np.ndarray, np.ndarray]:
    """Forward-mode frames [N, 64, 64, 3] and bends [N, 2] of every session in `folder`."""
    xs, ys = [], []
    for f in sorted(Path(folder).glob("*.h5")):
        frames = np.asarray(cached_frames(f, SIZE, progress=False))
        with h5py.File(f, "r") as h:
            st = h["steps"]
            label = st["label"][:] if "label" in st else st["action"][:]
            forward = st["mode"][:] == b"advance"
        xs.append(frames[forward])
        ys.append(label[forward, 1:])
    return np.concatenate(xs), np.concatenate(ys)


def demonstrator_steps(phantom: str, seeds: range) -> tuple[np.ndarray, np.ndarray]:
    """The demonstrator's forward steps in `phantom`: the frame it acted on and its bend."""
    from twin.episode import run_demonstrator_episode
    from twin.sim import make_twin

    xs, ys, last = [], [], {}

    def hook(obs, mode, status):
        if mode.name == "ADVANCE" and "rgb" in last:
            xs.append(resize_frame(last["rgb"], SIZE))
            ys.append(obs.action[1:].copy())
        last["rgb"] = obs.rgb

    with make_twin(phantom) as twin:
        for seed in seeds:
            last.clear()
            run_demonstrator_episode(twin, seed, render=True, on_step=hook, retract=False)
    return np.stack(xs), np.stack(ys)


class BendNet(nn.Module):
    def __init__(self):
        super().__init__()
        self.net = nn.Sequential(nn.Conv2d(3, 32, 5, 2, 2), nn.ReLU(), nn.Conv2d(32, 64, 3, 2, 1), nn.ReLU(),
                                 nn.Conv2d(64, 64, 3, 2, 1), nn.ReLU(), nn.Conv2d(64, 64, 3, 2, 1), nn.ReLU(),
                                 nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(64, 64), nn.ReLU(), nn.Linear(64, 2))

    def forward(self, images_uint8: torch.Tensor) -> torch.Tensor:
        return self.net(images_uint8.float() / 255.0)


def fit(x: np.ndarray, y: np.ndarray, jitter: bool, steps: int, progress: bool) -> BendNet:
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    net, cfg = BendNet(), ColorJitterConfig()
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    images = torch.from_numpy(x).permute(0, 3, 1, 2).contiguous()
    targets = torch.from_numpy(y / SCALE).float()
    for _ in tqdm(range(steps), desc="probe " + ("jitter" if jitter else "plain"), disable=not progress):
        b = torch.from_numpy(rng.integers(0, len(x), 64))
        batch, target = images[b], targets[b]
        if jitter:
            batch = torch.stack([jitter_image(im, rng, cfg) for im in batch])
        if rng.random() < 0.5:                              # mirrored: both bends flip
            batch, target = batch.flip(2, 3), -target
        loss = nn.functional.smooth_l1_loss(net(batch), target, beta=0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval()


def score(net: BendNet, x: np.ndarray, y: np.ndarray) -> dict:
    with torch.no_grad():
        pred = torch.cat([net(torch.from_numpy(x[i:i + 512]).permute(0, 3, 1, 2))
                          for i in range(0, len(x), 512)]).numpy()
    y = y / SCALE
    big = np.abs(y) > 0.1
    return {"sign_accuracy": round(float((np.sign(pred[big]) == np.sign(y[big])).mean()), 3),
            "mae_over_mean_abs": round(float(np.abs(pred - y).mean() / np.abs(y).mean()), 3), "steps": len(y)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", required=True, help="colon demonstrations (training)")
    p.add_argument("--heldout", required=True, help="a colon recording no training saw")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=1500)
    args = p.parse_args()
    torch.set_num_threads(2)
    train = colon_steps(args.data)
    tests = {"colon_heldout": colon_steps(args.heldout), "stomach": demonstrator_steps("stomach", range(4)),
             "lung": demonstrator_steps("lung", range(6))}
    report = {}
    for name, jitter in (("plain", False), ("color_jitter", True)):
        net = fit(*train, jitter, args.steps, True)
        report[name] = {test: score(net, *xy) for test, xy in tests.items()}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "probe_color_jitter.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
