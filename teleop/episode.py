"""One episode of the protocol (`twin.protocol`) driven through a control loop, whatever
is in control: the demonstrator in `record`, the policy's runtime in `eval closed-loop`,
a mixture of the two in DAgger. The judge's trigger goes to the loop's supervisor as a
monitor alarm or an utterance, which switches the instruction when it decides to."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from teleop.control_loop import ControlLoop
from twin.protocol import EpisodeJudge, EpisodeLimits, Outcome, Task, Verdict

StepHook = Callable[[object, Verdict], None]       # (observation after the step, its verdict)


@dataclass(frozen=True)
class LoopEpisode:
    outcome: Outcome
    steps: int
    triggered_at_step: int | None
    switched_at_step: int | None       # the first step under urgent retraction
    wrong_direction_steps: int

    @property
    def success(self) -> bool:
        return self.outcome.success


def run_loop_episode(loop: ControlLoop, seed: int, task: Task, limits: EpisodeLimits, *,
                     trigger: str, trigger_data: dict, trigger_fraction: float | None = None,
                     kind: str | None = None, instruction: str | None = None,
                     on_step: StepHook | None = None) -> LoopEpisode:
    """Reset the loop's twin with `seed` and drive the episode to its end. `trigger` is
    what raises the retraction (`teleop.supervision.MONITOR` or `SPEECH`) and
    `trigger_data` what it says; `kind` and `instruction` go to `ControlLoop.start_episode`."""
    twin = loop.twin
    obs = loop.start_episode(seed, kind=kind or task.value, instruction=instruction)
    judge = EpisodeJudge(twin.phantom, task, obs, trigger_fraction=trigger_fraction, limits=limits,
                         hz=twin.cfg.physics.control_hz, task_cfg=twin.cfg.task, start_mode=loop.mode)
    while True:
        obs = loop.step().obs
        verdict = judge.update(obs, loop.mode)
        if on_step is not None:
            on_step(obs, verdict)
        if verdict.trigger:
            loop.trigger(trigger, {**trigger_data, "path_mm": round(verdict.status.path_s_mm, 1)})
        if verdict.done:
            break
    loop.end_episode(success=verdict.outcome.success, outcome=verdict.outcome.value)
    return LoopEpisode(verdict.outcome, int(obs.step), judge.triggered_at, judge.switched_at,
                       judge.wrong_direction_steps)
