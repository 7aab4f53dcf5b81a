"""Real-like sessions made in the twin, with known distortions, for tests and examples:
a "robot" twin whose motors move `axial_scale` / `bend_scale` times as far per unit as
the nominal twin's, and which carries out each command `latency_ms` late, driven by the
demonstrator; the log keeps what the host loop would: the commanded absolute motor targets
with their send times and the frames with their capture times, both with timestamp
jitter, some frames dropped; optionally a camera at its own frame rate, and (LabCamera)
the frame a lab's capture card would record around the endoscope's circular image."""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from teleop.instructions import CANONICAL
from teleop.real.session import RealSession


@dataclass(frozen=True)
class Distortion:
    latency_ms: float = 0.0      # command -> motion, a whole number of control steps
    axial_scale: float = 1.0     # robot mm per M1 unit / twin's
    bend_scale: float = 1.0      # robot deg per M3/M4 unit / twin's
    jitter_ms: float = 0.0       # sd of the timestamp noise (clipped to +-20 ms)
    drop_rate: float = 0.0       # share of frames lost
    seed: int = 0
    camera_fps: float | None = None   # a camera at its own rate (None: one frame per control step)


@dataclass(frozen=True)
class LabCamera:
    """What a lab's capture card records of the tip view: the endoscope's image scaled to
    `image_px`, inside a circular mask (`circle`), centred on a black `width` x `height`
    frame (black bars at the sides of a 640x480 capture). For `export_mp4_csv(frame_of=)`."""

    width: int = 640
    height: int = 480
    image_px: int = 460
    circle: bool = True

    def __call__(self, view: np.ndarray) -> np.ndarray:
        n = self.image_px
        img = cv2.resize(view, (n, n), interpolation=cv2.INTER_AREA)
        if self.circle:
            yy, xx = np.mgrid[:n, :n] + 0.5 - n / 2
            img[xx ** 2 + yy ** 2 > (n / 2) ** 2] = 0
        frame = np.zeros((self.height, self.width, 3), np.uint8)
        x0, y0 = (self.width - n) // 2, (self.height - n) // 2
        frame[y0:y0 + n, x0:x0 + n] = img
        return frame


def make_real_like(phantom: str, steps: int, d: Distortion, reset_seed: int = 0,
                   switch_every: int | None = None) -> RealSession:
    """`steps` control steps of the demonstrator on the distorted robot; forward
    navigation throughout, or (`switch_every`) navigation and retraction in turn, that
    many steps each, as a long lab session goes in and out."""
    from twin.config import TwinConfig
    from twin.demonstrator import Demonstrator
    from twin.sim import Twin
    from twin.mode import Mode

    base = TwinConfig()
    robot_cfg = replace(base, scope=replace(base.scope, mm_per_unit=base.scope.mm_per_unit * d.axial_scale,
                                            deg_per_unit=base.scope.deg_per_unit * d.bend_scale))
    rng = np.random.default_rng(d.seed)
    hz = base.physics.control_hz
    delay = int(round(d.latency_ms * hz / 1e3))
    with Twin(phantom, robot_cfg) as robot:
        obs = robot.reset(seed=reset_seed)
        start_depth, start_bend = obs.depth_mm, tuple(obs.bend_deg)
        demonstrator = Demonstrator.for_twin(robot)
        targets, frames, frame_t = [], [obs.rgb], [0.0]
        commanded = robot.motors.copy()
        modes = [Mode.RETRACT if switch_every and (k // switch_every) % 2 else Mode.ADVANCE for k in range(steps)]
        # the host keeps its targets within the feeder's travel (M1 = -depth / mm per unit), as a
        # robot's soft limits do: a retraction held at the entry must not wind the target past it
        m1_range = sorted(-np.asarray(robot.depth_range_m) * 1e3 / robot_cfg.scope.mm_per_unit)
        for k in range(steps):
            a = np.asarray(demonstrator.act(obs, modes[k]), float)   # it sees the robot, and commands
            commanded = commanded + np.array([a[0], -a[0], a[2], a[1]])
            commanded[0] = np.clip(commanded[0], *m1_range)
            commanded[1] = -commanded[0]
            targets.append(commanded.copy())
            due = targets[k - delay] if k >= delay else None  # what the robot carries out now
            m = robot.motors
            act = np.zeros(3) if due is None else np.array([due[0] - m[0], due[3] - m[3], due[2] - m[2]])
            obs = robot.step(act)
            frames.append(obs.rgb)
            frame_t.append((k + 1) / hz)
    def jit(n: int) -> np.ndarray:
        return np.clip(rng.normal(0, d.jitter_ms / 1e3, n), -0.02, 0.02) if d.jitter_ms else np.zeros(n)

    frame_t = np.asarray(frame_t)
    if d.camera_fps:            # the camera samples the motion at its own times: the nearest step's view
        frame_t = np.arange(0.0, steps / hz + 1e-9, 1.0 / d.camera_fps)
        frames = [frames[int(k)] for k in np.round(frame_t * hz)]
    keep = np.ones(len(frames), bool)
    keep[1:] = rng.random(len(frames) - 1) >= d.drop_rate
    cam_t = frame_t[keep] + jit(int(keep.sum()))
    cmd_t = np.arange(steps) / hz + jit(steps)
    instructions = np.array([CANONICAL[int(m == Mode.RETRACT)] for m in modes])
    return RealSession(cam_t, np.stack(frames)[keep], cmd_t, np.asarray(targets), instructions,
                       np.array(["expert"] * steps), np.zeros(steps, bool), None, [], hz, phantom, start_depth, start_bend,
                       robot=f"twin with {d}")
