"""One demonstrator episode on a twin, judged by the episode protocol (`twin.protocol`):
a triggered retraction whose trigger is the target itself (advance to the target, then
retract to the start), or with `retract=False` a navigation. Shared by the CLI, the
benchmark and the tests; the caller may watch every step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from twin.demonstrator import Demonstrator, DemonstratorConfig
from twin.mode import Mode
from twin.protocol import EpisodeJudge, EpisodeLimits, Outcome, Task
from twin.sim import Observation, Twin
from twin.tasks import TaskStatus

StepHook = Callable[[Observation, Mode, TaskStatus], None]
Actor = Callable[[Observation, Mode], np.ndarray]


@dataclass(frozen=True)
class EpisodeResult:
    outcome: Outcome
    reached_target: bool              # the tip was in a target region while advancing
    steps_forward: int
    steps_back: int
    wrong_direction_steps: int
    max_contact_force_n: float
    clipped_actions: int
    target: int
    duration_s: float
    bend_limit_fraction: float        # steps whose bend command sits at the motors' per-step limit

    @property
    def success(self) -> bool:
        return self.outcome.success

    @property
    def returned_to_start(self) -> bool:
        return self.outcome is Outcome.BACK_AT_START

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d.update(outcome=self.outcome.value, success=self.success, returned_to_start=self.returned_to_start)
        return d


def bend_at_limit(action, max_step_units) -> bool:
    """The step's bend command sits at the motors' per-step limit (bang-bang bending)."""
    return bool(np.any(np.abs(np.asarray(action)[1:]) >= 0.99 * np.asarray(max_step_units[1:])))


def run_demonstrator_episode(twin: Twin, seed: int, max_steps: int = 1500, retract: bool = True,
                             on_step: StepHook | None = None, render: bool = False,
                             demonstrator_cfg: DemonstratorConfig | None = None,
                             options: dict | None = None, act: Actor | None = None,
                             trigger_fraction: float | None = None) -> EpisodeResult:
    """`options` go to `Twin.reset`; with a `target` (e.g. {"target": 3}) the episode
    goes to that target, without one to the phantom's task (any target). `act(obs, mode)`
    drives instead of the demonstrator (a replay, say). The retraction's trigger is the
    target, or `trigger_fraction` of the way there."""
    obs = twin.reset(seed=seed, options=options)
    target = (options or {}).get("target")
    demonstrator = Demonstrator.for_twin(twin, demonstrator_cfg, target)
    hz = twin.cfg.physics.control_hz
    limits = EpisodeLimits(nav_max_s=None, trigger_max_s=None, retract_max_s=None, episode_max_s=max_steps / hz)
    judge = EpisodeJudge(twin.phantom, Task.RETRACTION if retract else Task.NAVIGATION, obs,
                         trigger_fraction=trigger_fraction, limits=limits, hz=hz, task_cfg=twin.cfg.task, target=target)
    mode, fwd, back, max_force, at_limit, reached = Mode.ADVANCE, 0, 0, 0.0, 0, False
    while True:
        action = demonstrator.act(obs, mode) if act is None else act(obs, mode)
        at_limit += bend_at_limit(action, twin.cfg.scope.max_step_units)
        obs = twin.step(action, render=render)
        verdict = judge.update(obs, mode)
        max_force = max(max_force, obs.contact_force_n)
        if on_step is not None:
            on_step(obs, mode, verdict.status)
        fwd, back = fwd + (mode is Mode.ADVANCE), back + (mode is Mode.RETRACT)
        reached |= mode is Mode.ADVANCE and verdict.status.at_target
        if verdict.done:
            break
        if verdict.trigger:          # no supervisor here: the next step is already under retraction
            mode = Mode.RETRACT
            demonstrator.reset()
    return EpisodeResult(verdict.outcome, reached, fwd, back, judge.wrong_direction_steps, float(max_force),
                         twin.clip_count, twin.target, (fwd + back) / hz, at_limit / max(fwd + back, 1))
