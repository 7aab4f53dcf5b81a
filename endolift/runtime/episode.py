"""One trial of the closed-loop pilot (paper, "Closed-Loop Phantom Evaluation") through a
control loop, whatever is in control (the policy's runtime, or a mixture of it and the
demonstrator in DAgger): the episode protocol (`twin.protocol`) with the trial's
trigger (a simulated SpO2 drop or an urgent utterance) and a trace of every step."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from teleop.episode import run_loop_episode
from teleop.supervision import MONITOR, SPEECH
from twin.mode import Mode
from twin.protocol import TRIAL_LIMITS, EpisodeLimits, Outcome, Task

TRIGGER_DATA = {MONITOR: {"origin": "trial", "signal": "spo2", "value": 84.0},
                SPEECH: {"origin": "trial", "utterance": "stop, pull back", "confidence": 0.9}}


@dataclass
class EpisodeResult:
    outcome: Outcome
    steps: int
    triggered_at_step: int | None
    switched_at_step: int | None
    wrong_direction_steps: int
    # per step: executed action [3], contact force (N), |bend| (deg), 1 under urgent retraction
    trace: np.ndarray = field(repr=False)

    @property
    def success(self) -> bool:
        return self.outcome.success


def run_protocol_episode(loop, seed: int, task: Task, trigger: str, trigger_fraction: float,
                         limits: EpisodeLimits = TRIAL_LIMITS, kind: str | None = None) -> EpisodeResult:
    """Start an episode on the loop's twin with `seed` and drive it to its end."""
    trace = []

    def record(obs, verdict):
        trace.append((*obs.action, obs.contact_force_n, float(np.hypot(*obs.bend_deg)), loop.mode == Mode.RETRACT))

    task = Task(task)
    res = run_loop_episode(loop, seed, task, limits, trigger=trigger, trigger_data=TRIGGER_DATA[trigger],
                           trigger_fraction=trigger_fraction, kind=kind or f"closed_loop_{task.value}",
                           on_step=record)
    return EpisodeResult(res.outcome, res.steps, res.triggered_at_step, res.switched_at_step,
                         res.wrong_direction_steps, np.asarray(trace, dtype=np.float64).reshape(-1, 6))
