"""The demonstrator: a scripted driver with privileged access to the centerline.

Two steering styles, selectable so that one can be measured against the other:

- `lumen` (the default): steer as an endoscopist does, towards the opening the tip
  camera shows (`twin.lumen_view`), by a bend proportional to the angle to it and
  limited in rate, never saturating the motors; advance fast when the opening is
  centred, slowly when it is off axis. Under urgent retraction straighten the tip while
  pulling back at full speed, re-centring only when the opening leaves the view. With no
  opening in view (the lens against the wall) pull back gently and re-aim along the
  centerline.
- `centerline`: the first demonstrator. Steer the tip towards a look-ahead point on the
  path, correcting a fixed fraction of the error per step (the per-step motor limit
  caps most corrections, so it bends bang-bang), and keep aiming there while
  retracting.

Both back off when the tip makes no progress, ease off when the tip presses the wall,
and pull back to reduce a loop when far more tube is inserted than the tip has
travelled: causes the policy can see (the view) or feel (contact, depth). Each back-off
is reported (`pop_backoffs`) with its reason, so that a session tells a deliberate
back-off from an error."""

from __future__ import annotations

import dataclasses
import math
from collections import deque

from typing import Callable, Sequence

import numpy as np

from twin.centerline import Centerline
from twin.config import CENTERLINE, LUMEN, DemonstratorConfig, ScopeConfig
from twin.errors import TwinError
from twin.lumen_view import LumenSighting
from twin.state import Observation
from twin.mode import Mode

# back-off reasons, as logged
NO_PROGRESS, CONTACT, LOOP, NO_VIEW = "no progress", "tip contact", "loop in the shaft", "no lumen in view"


class Demonstrator:
    def __init__(self, paths: Sequence[Centerline], scope: ScopeConfig, start_s_m: float,
                 cfg: DemonstratorConfig | None = None, view: Callable[..., LumenSighting] | None = None):
        """paths: the routes to the targets (the one the tip is nearest is followed);
        start_s_m: arc length of the tip at zero insertion depth; `view(toward)` sights the
        lumen from the current tip pose, preferring the route direction `toward` (lumen
        steering needs it: `for_twin` wires it)."""
        self.paths = tuple(paths)
        self.path = self.paths[0]
        self.scope = scope
        self.start_s_mm = start_s_m * 1e3
        self.cfg = cfg or DemonstratorConfig()
        if self.cfg.steering == LUMEN and view is None:
            raise TwinError("lumen steering needs the twin's lumen view (use Demonstrator.for_twin)")
        self.view = view
        self._history: deque[float] = deque(maxlen=self.cfg.stuck_steps + 1)
        self._backoff = 0
        self._stuck_runs = 0        # back-offs for no progress in a row (cleared by progress)
        self._reducing = False
        self._last_depth: float | None = None
        self._last_sight: np.ndarray | None = None
        self._off_steps: dict[str, int] = {}   # per easing condition: steps since it was last in force
        self._backoffs: list[str] = []

    @classmethod
    def for_twin(cls, twin, cfg: DemonstratorConfig | None = None, target: int | None = None) -> "Demonstrator":
        """The demonstrator in a twin, seeing through its tip camera, to `target`; None:
        lumen steering goes to any of the phantom's targets (the lung's eight endpoints),
        centerline steering to the twin's drawn target, as it always did."""
        cfg = cfg or DemonstratorConfig()
        if target is None and cfg.steering == CENTERLINE:
            target = twin.target
        paths = twin.paths if target is None else [twin.paths[target]]
        return cls(paths, twin.cfg.scope, twin.start_s, cfg, view=twin.sight_lumen)

    def reset(self) -> None:
        self._history.clear()
        self._backoff = 0
        self._stuck_runs = 0
        self._reducing = False
        self._last_depth = None
        self._last_sight = None
        self._off_steps.clear()

    def pop_backoffs(self) -> list[str]:
        """Reasons of the back-offs begun since the last call."""
        out, self._backoffs = self._backoffs, []
        return out

    def act(self, obs: Observation, mode: Mode) -> np.ndarray:
        """The next action [a_fwd, a_ud, a_lr] in motor units for this observation."""
        if len(self.paths) > 1:         # the route the tip is on (they share their trunk)
            self.path = min(self.paths, key=lambda p: p.project(obs.tip_rest_m)[1])
        s, _ = self.path.project(obs.tip_rest_m)
        retract = mode == Mode.RETRACT
        bend = np.asarray(obs.bend_deg, dtype=np.float64)
        if self._stuck(s, retract):
            steps = self.cfg.backoff_steps
            if retract and self._stuck_runs % 2 == 0:      # unhooking (`_lumen`): as long as the release takes
                steps = max(steps, math.ceil(float(np.hypot(*bend)) / self.cfg.max_rate_deg))
            self._start_backoff(NO_PROGRESS, steps)
        if self.cfg.steering == CENTERLINE:
            a_fwd, d_bend = self._centerline(obs, s, bend, retract)
        else:
            a_fwd, d_bend = self._lumen(obs, s, bend, retract)
        lim = np.asarray(self.scope.max_step_units[1:])
        a_ud, a_lr = np.clip(d_bend / self.scope.deg_per_unit, -lim, lim)
        return np.array([a_fwd, a_ud, a_lr])

    # -- the two styles: (a_fwd in units, bend change [2] in degrees) ---------------------------------
    def _aim_point(self, s: float) -> np.ndarray:
        """The centerline look-ahead point, world [3]."""
        c = self.cfg
        la = max(c.lookahead_min_mm * 1e-3, c.lookahead_radius_factor * self.path.radius_at(s))
        if s + la > self.path.length:    # past the end: keep aiming along the last tangent
            return self.path.points[-1] + self.path.tangent_at(self.path.length) * (s + la - self.path.length)
        return self.path.point_at(s + la)

    def _aim_error(self, obs: Observation, s: float) -> np.ndarray:
        """(up, right) degrees from the optical axis to the centerline look-ahead point."""
        v = obs.tip_rot.T @ (self._aim_point(s) - obs.tip_rest_m)     # aim point in the camera frame
        return np.degrees([math.atan2(-v[1], v[2]), math.atan2(v[0], v[2])])

    def _centerline(self, obs, s, bend, retract):
        c = self.cfg
        err = self._aim_error(obs, s)
        max_bend = c.retract_max_bend_deg if retract else c.max_bend_deg
        target = np.clip(bend + c.steer_gain * err, -max_bend, max_bend)
        if retract and self._backoff > 0:
            target = 0.5 * bend                              # straighten to free a hooked tip
        if retract:
            self._backoff = max(0, self._backoff - 1)
            return c.retract_units, target - bend
        misalign = float(np.hypot(*err))
        speed = c.advance_units * float(np.clip(1.0 - (misalign - c.slow_angle_deg) / 45.0, 0.25, 1.0))
        return self._forward(obs, s, -speed), target - bend

    def _lumen(self, obs, s, bend, retract):
        c = self.cfg
        # retracting, the route is the way back: what is in view ahead is only watched.
        # Advancing, the route and the opening followed a step ago pick among openings
        # of about the same depth, so the aim does not flip between them.
        toward = None
        if not retract:
            route = self._aim_point(s) - obs.tip_rest_m
            toward = route / (np.linalg.norm(route) + 1e-12)
            if self._last_sight is not None:
                toward = toward + c.aim_memory * self._last_sight
        sight = self.view(toward)
        self._last_sight = sight.direction if sight.visible else None
        if retract:
            # straighten while the opening stays in view; re-centre only what leaves it.
            # Stuck (the tip hooked at a flexure): re-centre fully, the tip then follows
            # the lumen's curve back instead of wedging across it; stuck again, the bend
            # itself holds the tip behind the fold: release it all while pulling.
            unhook = self._backoff > 0 and self._stuck_runs % 2 == 0
            recentre = 0.0 if self._backoff > 0 else c.recentre_deg
            self._backoff = max(0, self._backoff - 1)
            if unhook:
                return c.retract_units, self._limit(bend, -bend, c.max_rate_deg)
            d = -c.straighten_rate * bend
            off = float(np.hypot(*sight.error_deg))
            if sight.visible and off > recentre:
                d = d + c.lumen_gain * sight.error_deg * (1.0 - recentre / off)
            magnitude = float(np.hypot(*bend))
            slower = 1.0 - (magnitude - c.retract_bent_deg) / 60.0
            speed = c.retract_units * float(np.clip(slower, c.retract_min_speed, 1.0))
            return speed, self._limit(bend, d, c.straighten_max_deg)
        # a short view is no wall in the way where the route itself ends there (a dead end
        # as narrow as the view's reach): go on along the route
        dead_end = (self.path.length - s) * 1e3 <= sight.depth_mm + c.dead_end_margin_mm
        if not sight.visible:
            along_route = self._limit(bend, c.lumen_gain * self._aim_error(obs, s))
            if self._condition(NO_VIEW, not dead_end):
                return 0.5 * c.backoff_units, along_route
            return self._forward(obs, s, -0.5 * c.advance_units), along_route
        self._condition(NO_VIEW, False)
        err = sight.error_deg
        misalign = float(np.hypot(*err))
        speed = c.advance_units * float(np.clip(1.0 - (misalign - c.align_slow_deg) /
                                                (c.align_stop_deg - c.align_slow_deg), 0.1, 1.0))
        a_fwd = self._forward(obs, s, -speed)
        hooked = a_fwd > 0 and self._last_depth is not None and obs.depth_mm > self._last_depth - c.hooked_mm
        self._last_depth = obs.depth_mm
        pressing = obs.tip_contact_force_n > c.contact_backoff_n
        if hooked or pressing:      # the bent tip holds the shaft at a fold, or presses the wall: relax it
            return a_fwd, self._limit(bend, -c.relax_rate * bend)
        return a_fwd, self._limit(bend, c.lumen_gain * err)

    def _limit(self, bend: np.ndarray, d: np.ndarray, rate: float | None = None) -> np.ndarray:
        """A bend change within the rate limit that keeps |bend| within max_bend_deg."""
        c = self.cfg
        rate = c.max_rate_deg if rate is None else rate
        d = np.clip(d, -rate, rate)
        new = bend + d
        mag = float(np.hypot(*new))
        if mag > c.max_bend_deg:
            new *= c.max_bend_deg / mag
        return new - bend

    def _forward(self, obs: Observation, s: float, a_fwd: float) -> float:
        """The axial command of an advance, unless a loop, a back-off or contact says otherwise."""
        c = self.cfg
        slack = obs.depth_mm + self.start_s_mm - s * 1e3
        if slack > c.loop_slack_mm and not self._reducing:
            self._reducing = True
            self._backoffs.append(LOOP)
        if self._reducing:
            self._reducing = slack > c.loop_reduced_mm
            self._history.clear()
            return c.backoff_units
        if self._backoff > 0:
            self._backoff -= 1
            return c.backoff_units
        if self._condition(CONTACT, obs.tip_contact_force_n > c.contact_backoff_n):
            return 0.3 * c.backoff_units
        return a_fwd

    def _condition(self, reason: str, now: bool) -> bool:
        """Track a condition that makes the demonstrator ease off; report its onset (once
        per episode of it: it must have been off for `report_gap_steps` to count again)."""
        off = self._off_steps.get(reason, self.cfg.report_gap_steps)
        if now and off >= self.cfg.report_gap_steps:
            self._backoffs.append(reason)
        self._off_steps[reason] = 0 if now else off + 1
        return now

    def _start_backoff(self, reason: str, steps: int) -> None:
        if self._backoff == 0:
            self._backoffs.append(reason)
        self._backoff = max(self._backoff, steps)

    def _stuck(self, s: float, retract: bool) -> bool:
        """No progress along the path over the last `stuck_steps` steps."""
        c = self.cfg
        self._history.append(s)
        if self._backoff > 0 or len(self._history) < self._history.maxlen:
            return False
        progress = (self._history[0] - s if retract else s - self._history[0]) * 1e3
        if progress < c.stuck_progress_mm:
            self._history.clear()
            self._stuck_runs += 1
            return True
        self._stuck_runs = 0
        return False


def demonstrator_label(twin, obs: Observation, mode: Mode, cfg: DemonstratorConfig | None = None) -> np.ndarray:
    """The demonstrator's action from the state behind `obs` with nothing remembered and
    nothing felt: a fresh demonstrator (no back-off under way, no progress history) and no
    contact force (the result of the last physics step, not part of the state). So it is
    a function of the twin's state alone: restore the state, and the label is the same.
    DAgger labels the states the policy visits with it."""
    felt_nothing = dataclasses.replace(obs, contact_force_n=0.0, tip_contact_force_n=0.0)
    return Demonstrator.for_twin(twin, cfg).act(felt_nothing, mode)
