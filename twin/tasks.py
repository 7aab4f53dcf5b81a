"""Task checks of the closed-loop protocol: navigation success (tip in a target
region: by default any of the phantom's, which for the lung is any of its eight distal
branch endpoints, as in the paper's protocol; or one given target), retraction success (after going deeper, the tip back within the start region's
extent along the lumen, or behind it), stuck detection and the count of wrong-direction axial steps."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from twin.config import TaskConfig
from twin.mode import Mode
from twin.phantoms import Phantom

__all__ = ["Mode", "TaskMonitor", "TaskStatus", "axial_class"]


@dataclass(frozen=True)
class TaskStatus:
    path_s_mm: float            # tip's arc length along the path to the active target
    off_center_mm: float        # tip distance from that centerline
    at_target: bool
    at_start: bool              # tip inside the start sphere
    retracted: bool             # after having gone deeper: back inside the start region's extent
                                # along the path (or behind it), wherever the bent tip points
    stuck: bool
    wrong_direction_steps: int


def axial_class(a_fwd: float, deadband: float) -> str:
    """'advance', 'retract' or 'hold' for one axial command (a_fwd < 0 advances)."""
    if a_fwd < -deadband:
        return "advance"
    if a_fwd > deadband:
        return "retract"
    return "hold"


class TaskMonitor:
    """Feed it every observation of an episode, with the mode in force at that step.
    `target` None: the phantom's navigation task, any target region, progress measured
    along the route the tip is on (the routes share their trunk); an index: that target
    and its route only."""

    def __init__(self, phantom: Phantom, target: int | None = None, cfg: TaskConfig | None = None):
        self.phantom = phantom
        self.cfg = cfg or TaskConfig()
        self.target = target
        indices = range(len(phantom.targets)) if target is None else [target]
        self.paths = [phantom.path_to(k) for k in indices]
        self.path = self.paths[0]
        # a retraction that withdraws past the start sphere with the tip bent against the
        # wall has still withdrawn: arc length back to the far side of the start region
        s0, _ = self.path.project(phantom.start.center)
        self._retracted_s = s0 + phantom.start.radius
        self._went_in = False
        self.wrong_direction_steps = 0
        self._window: deque[tuple[float, float]] = deque(maxlen=self.cfg.stuck_window_steps)
        self._mode: Mode | None = None

    def trigger_path_mm(self, start_mm: float, fraction: float) -> float:
        """Where a planned trigger fires: arc length (mm) `fraction` of the way from
        `start_mm` to the end of the shortest route."""
        return start_mm + fraction * (min(p.length for p in self.paths) * 1e3 - start_mm)

    def update(self, tip_pos_m: np.ndarray, a_fwd: float, mode: Mode) -> TaskStatus:
        s, off = min((p.project(np.asarray(tip_pos_m)) for p in self.paths), key=lambda so: so[1])
        cls = axial_class(a_fwd, self.cfg.axial_deadband_units)
        if (mode == Mode.ADVANCE and cls == "retract") or (mode == Mode.RETRACT and cls == "advance"):
            self.wrong_direction_steps += 1
        if mode != self._mode:           # a switch of direction: progress counts from here
            self._window.clear()
            self._mode = mode
        self._window.append((s, abs(a_fwd)))
        stuck = False
        if len(self._window) == self._window.maxlen:
            progress = abs(self._window[-1][0] - self._window[0][0]) * 1e3
            commanded = sum(a for _, a in self._window)
            stuck = commanded >= self.cfg.stuck_min_command_units and progress < self.cfg.stuck_min_progress_mm
        at_start = self.phantom.start.contains(tip_pos_m)
        self._went_in |= s > self._retracted_s
        retracted = self._went_in and (at_start or s <= self._retracted_s)
        targets = self.phantom.targets if self.target is None else [self.phantom.targets[self.target]]
        return TaskStatus(s * 1e3, off * 1e3, any(t.contains(tip_pos_m) for t in targets),
                          at_start, retracted, stuck, self.wrong_direction_steps)
