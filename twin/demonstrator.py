"""The demonstrator: a scripted driver with privileged access to the centerline.

Advancing, it steers the tip towards a look-ahead point on the path to the target and
pushes while the tip points down the lumen; retracting, it pulls back while steering
towards the same look-ahead point, which keeps the lumen centred in the view. What an
endoscopist does at a flexure it does too: when the tip makes no progress it backs off
and re-aims, and when the shaft has formed a loop (far more tube inserted than the tip
has travelled) it pulls back until the loop is reduced. It drives headless
recording."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from twin.centerline import Centerline
from twin.config import ScopeConfig
from twin.sim import Observation
from twin.tasks import Mode


@dataclass(frozen=True)
class DemonstratorConfig:
    advance_units: float = 50.0       # |a_fwd| per step when aligned (2.5 mm/step)
    retract_units: float = 50.0
    steer_gain: float = 0.45          # fraction of the aiming error corrected per step
    lookahead_min_mm: float = 12.0
    lookahead_radius_factor: float = 1.0
    slow_angle_deg: float = 35.0      # beyond this misalignment the advance slows down
    backoff_steps: int = 12
    backoff_units: float = 40.0
    stuck_steps: int = 25
    stuck_progress_mm: float = 2.0
    max_bend_deg: float = 100.0       # the demonstrator never asks for more (no retroflexion)
    loop_slack_mm: float = 45.0       # inserted tube minus tip travel that counts as a loop
    loop_reduced_mm: float = 15.0     # pull back until the slack is this small
    retract_max_bend_deg: float = 40.0  # a strongly bent tip hooks on folds when pulled
    contact_backoff_n: float = 0.6    # tip pressing harder than this: ease off


class Demonstrator:
    def __init__(self, path: Centerline, scope: ScopeConfig, start_s_m: float, cfg: DemonstratorConfig | None = None):
        """start_s_m: arc length of the tip at zero insertion depth."""
        self.path = path
        self.scope = scope
        self.start_s_mm = start_s_m * 1e3
        self.cfg = cfg or DemonstratorConfig()
        self._history: deque[float] = deque(maxlen=self.cfg.stuck_steps + 1)
        self._backoff = 0
        self._reducing = False

    def reset(self) -> None:
        self._history.clear()
        self._backoff = 0
        self._reducing = False

    def act(self, obs: Observation, mode: Mode) -> np.ndarray:
        """The next action [a_fwd, a_ud, a_lr] in motor units for this observation."""
        c, sc = self.cfg, self.scope
        tip_pos_m, tip_rot = obs.tip_pos_m, obs.tip_rot
        s, _ = self.path.project(tip_pos_m)
        radius = self.path.radius_at(s)
        la = max(c.lookahead_min_mm * 1e-3, c.lookahead_radius_factor * radius)
        aim = self.path.point_at(s + la)
        if s + la > self.path.length:    # past the end: keep aiming along the last tangent
            aim = self.path.points[-1] + self.path.tangent_at(self.path.length) * (s + la - self.path.length)
        v = tip_rot.T @ (aim - tip_pos_m)                    # aim point in the camera frame
        err = np.degrees([math.atan2(-v[1], v[2]), math.atan2(v[0], v[2])])   # (+up, +right)
        bend = np.asarray(obs.bend_deg, dtype=np.float64)
        retract = mode == Mode.RETRACT
        max_bend = c.retract_max_bend_deg if retract else c.max_bend_deg
        stuck = self._stuck(s, retract)
        if stuck:
            self._backoff = c.backoff_steps
        target = np.clip(bend + c.steer_gain * err, -max_bend, max_bend)
        if retract and self._backoff > 0:
            target = 0.5 * bend                              # straighten to free a hooked tip
        lim = np.asarray(sc.max_step_units[1:])
        a_ud, a_lr = np.clip((target - bend) / sc.deg_per_unit, -lim, lim)
        if retract:
            self._backoff = max(0, self._backoff - 1)
            return np.array([c.retract_units, a_ud, a_lr])
        slack = obs.depth_mm + self.start_s_mm - s * 1e3
        if slack > c.loop_slack_mm:
            self._reducing = True
        if self._reducing:
            self._reducing = slack > c.loop_reduced_mm
            self._history.clear()
            return np.array([c.backoff_units, a_ud, a_lr])
        if self._backoff > 0:
            self._backoff -= 1
            return np.array([c.backoff_units, a_ud, a_lr])
        if obs.tip_contact_force_n > c.contact_backoff_n:
            return np.array([0.3 * c.backoff_units, a_ud, a_lr])
        misalign = float(np.hypot(*err))
        speed = c.advance_units * float(np.clip(1.0 - (misalign - c.slow_angle_deg) / 45.0, 0.25, 1.0))
        return np.array([-speed, a_ud, a_lr])

    def _stuck(self, s: float, retract: bool) -> bool:
        """No progress along the path over the last `stuck_steps` steps."""
        c = self.cfg
        self._history.append(s)
        if self._backoff > 0 or len(self._history) < self._history.maxlen:
            return False
        progress = (self._history[0] - s if retract else s - self._history[0]) * 1e3
        if progress < c.stuck_progress_mm:
            self._history.clear()
            return True
        return False
