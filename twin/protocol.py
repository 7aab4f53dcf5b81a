"""The episode protocol, defined once (paper, "Closed-Loop Phantom Evaluation") for every
episode the project runs: the demonstrator's own runs (`twin.episode`), `record`,
`eval closed-loop`, DAgger's rollouts and the Gymnasium environment.

Two tasks, both starting in the start region under forward navigation:

- navigation: until the tip is in a target region (any of the phantom's, the lung's
  eight endpoints, or one given target);
- triggered retraction: forward navigation until the trigger, then urgent retraction
  until the tip is back at the start.

The trigger fires once, at the first step where the tip is `trigger_fraction` of the
way along the shortest route (`TaskMonitor.trigger_path_mm`), is in a target region, or
the episode has run `trigger_max_s`. The caller acts on it: a supervisor switches the
instruction, at once or after its detection latency.

An episode ends under the mode in force at the step:

- forward navigation with no trigger planned: the tip in a target region, REACHED_TARGET;
- urgent retraction: back at the start, BACK_AT_START; `retract_max_s` after the
  switch, TIMEOUT;
- any: stuck (`TaskStatus.stuck`) for `stuck_end_s` in a row, STUCK; past the episode's
  time limit, TIMEOUT.

"Back at the start" is `TaskStatus.retracted`: after the tip has gone deeper than the
start region, its arc length along the lumen is back within the start region's far
extent, or the tip is inside the start sphere. The sphere alone would fail a scope that
has withdrawn fully with its bent tip against the wall beside the sphere.

Success is REACHED_TARGET or BACK_AT_START, nothing else. The limits are the one thing
each use sets for itself: the paper's trials (`TRIAL_LIMITS`) and a demonstration
(`DEMONSTRATION_LIMITS`) allow different times."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from twin.config import TaskConfig
from twin.mode import Mode
from twin.phantoms import Phantom
from twin.tasks import TaskMonitor, TaskStatus


class Task(StrEnum):
    NAVIGATION = "navigation"
    RETRACTION = "retraction"      # triggered retraction: forward, the trigger, then back


class Outcome(StrEnum):
    REACHED_TARGET = "reached target"
    BACK_AT_START = "back at start"
    TIMEOUT = "timeout"
    STUCK = "stuck"

    @property
    def success(self) -> bool:
        return self in (Outcome.REACHED_TARGET, Outcome.BACK_AT_START)


@dataclass(frozen=True)
class EpisodeLimits:
    """Time limits in seconds of episode time (control steps at the control rate); None: none."""

    nav_max_s: float | None = 60.0        # navigation: not in a target region by then, TIMEOUT
    trigger_max_s: float | None = 20.0    # triggered retraction: the trigger fires by then at the latest
    retract_max_s: float | None = 30.0    # triggered retraction: not back at the start this long after the switch
    episode_max_s: float | None = None    # any episode (None: nav_max_s, or trigger_max_s + retract_max_s)
    stuck_end_s: float | None = None      # stuck this long in a row, STUCK (None: a stuck tip goes on)

    def max_steps(self, task: Task, hz: float) -> int | None:
        limit = self.episode_max_s
        if limit is None and task is Task.NAVIGATION:
            limit = self.nav_max_s
        elif limit is None and self.trigger_max_s is not None and self.retract_max_s is not None:
            limit = self.trigger_max_s + self.retract_max_s
        return None if limit is None else int(hz * limit)


TRIAL_LIMITS = EpisodeLimits()        # the closed-loop pilot's trials and DAgger's rollouts
# a recorded demonstration: 75 s in all, the trigger only where the plan puts it
DEMONSTRATION_LIMITS = EpisodeLimits(nav_max_s=None, trigger_max_s=None, retract_max_s=None, episode_max_s=75.0)


@dataclass(frozen=True)
class Verdict:
    status: TaskStatus
    trigger: bool                # the trigger fires at this step: switch to urgent retraction
    outcome: Outcome | None      # the episode ended at this step

    @property
    def done(self) -> bool:
        return self.outcome is not None


class EpisodeJudge:
    """One episode's referee. Give it the observation right after the reset, then the
    observation after every step with the mode that step ran under."""

    def __init__(self, phantom: Phantom, task: Task, start_obs, *, trigger_fraction: float | None = None,
                 limits: EpisodeLimits = TRIAL_LIMITS, hz: float = 20.0, task_cfg: TaskConfig | None = None,
                 target: int | None = None, start_mode: Mode = Mode.ADVANCE):
        """`trigger_fraction` None: a triggered retraction's trigger fires only at a target
        (or after `trigger_max_s`). `target`: that target only, else any of the phantom's."""
        self.task, self.limits, self.hz = Task(task), limits, hz
        self.monitor = TaskMonitor(phantom, target, task_cfg)
        self.status = self.monitor.update(start_obs.tip_rest_m, 0.0, start_mode)
        self.trigger_mm = (None if trigger_fraction is None
                           else self.monitor.trigger_path_mm(self.status.path_s_mm, trigger_fraction))
        self.max_steps = limits.max_steps(self.task, hz)
        self._stuck_end = None if limits.stuck_end_s is None else int(round(limits.stuck_end_s * hz))
        self.triggered_at: int | None = None
        self.switched_at: int | None = None
        self.stuck_steps = 0              # steps in a row flagged stuck
        self.outcome: Outcome | None = None

    def _trigger_due(self, obs, st: TaskStatus) -> bool:
        if self.task is not Task.RETRACTION or self.triggered_at is not None:
            return False
        lim = self.limits.trigger_max_s
        return (st.at_target or (self.trigger_mm is not None and st.path_s_mm >= self.trigger_mm)
                or (lim is not None and obs.time_s >= lim))

    def update(self, obs, mode: Mode) -> Verdict:
        st = self.status = self.monitor.update(obs.tip_rest_m, obs.action[0], mode)
        step = int(obs.step)
        self.stuck_steps = self.stuck_steps + 1 if st.stuck else 0
        trigger = mode is Mode.ADVANCE and self._trigger_due(obs, st)
        if trigger:
            self.triggered_at = step
        if mode is Mode.RETRACT and self.switched_at is None:
            self.switched_at = step
        outcome = None
        if mode is Mode.ADVANCE:
            if self.task is Task.NAVIGATION and st.at_target:
                outcome = Outcome.REACHED_TARGET
        elif st.retracted:
            outcome = Outcome.BACK_AT_START
        elif self.limits.retract_max_s is not None and (step - self.switched_at) / self.hz > self.limits.retract_max_s:
            outcome = Outcome.TIMEOUT
        if outcome is None and self._stuck_end is not None and self.stuck_steps >= self._stuck_end:
            outcome = Outcome.STUCK
        if outcome is None and self.max_steps is not None and step >= self.max_steps:
            outcome = Outcome.TIMEOUT
        self.outcome = outcome
        return Verdict(st, trigger, outcome)

    @property
    def wrong_direction_steps(self) -> int:
        return self.monitor.wrong_direction_steps

