"""A user's own policy, in closed loop through the project's one policy interface
(`endolift.policy.interface`):

    endolift-twin eval closed-loop --policy examples.route_follower:RouteFollower --trials 2
    endolift-twin eval closed-loop --policy examples.route_follower:RouteFollower=0.5   # Class.load("0.5")

Run from the repository root (a `module:Class` spec is imported with the working
directory on the path, as uvicorn does). A policy declares what it reads besides the
frame, the instruction and the previous action (`inputs`), and returns a `Chunk` of H x 3
motor actions from `predict`; batches are lists of instructions and [B, H, W, 3] frames.

This one never looks at the frame: it advances at a fixed speed bending towards the
route cue (`twin.route`: the planned route's direction from the tip, camera frame x
right, y down), and under a retraction instruction retracts straightening the tip
(proprioception: the achieved bend). It shows what the route
cue alone is worth, the question `eval closed-loop --ablate frames` asks of a learnt
policy."""

from __future__ import annotations

import numpy as np

from endolift.policy.interface import Chunk, PolicyInputs, as_chunk, batch_texts, broadcast_rows, frame_batch

RETRACT_WORDS = ("retract", "pull back", "withdraw", "back out", "reverse")


class RouteFollower:
    inputs = PolicyInputs(proprio=True, route=True)

    def __init__(self, speed: float = 0.6, gain: float = 1.5):
        self.speed = speed          # axial speed, normalized (1 = 60 motor units per step)
        self.gain = gain            # bend command per unit of the route cue's lateral component

    @classmethod
    def load(cls, arg: str) -> "RouteFollower":
        """`module:RouteFollower=SPEED` (the spec's text after `=`)."""
        return cls(speed=float(arg))

    def predict(self, rgb, instruction, prev_action, seed=0, proprio=None, route=None) -> Chunk:
        b = len(frame_batch(rgb, self.inputs.image_size))
        texts = batch_texts(instruction, b)
        cue = broadcast_rows(route, b, 3, "route cues")
        bend = broadcast_rows(proprio, b, 6, "proprio rows")[:, 2:4]        # achieved bend / 90 deg (ud, lr)
        retract = np.array([any(w in t.lower() for w in RETRACT_WORDS) for t in texts])
        step = np.zeros((b, 3))
        step[:, 0] = np.where(retract, self.speed, -self.speed)      # a_fwd < 0 advances
        # +a_ud turns the view up (the route's y, down, must be brought to 0), +a_lr right
        steer = np.stack([-cue[:, 1], cue[:, 0]], axis=1)
        step[:, 1:] = np.clip(self.gain * np.where(retract[:, None], -bend, steer), -1, 1)
        norm = np.repeat(step[:, None, :], self.inputs.horizon, axis=1)
        return as_chunk(norm, self.inputs.action_scale, np.asarray(rgb).ndim == 3)
