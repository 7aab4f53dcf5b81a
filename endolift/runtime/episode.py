"""One episode of the closed-loop protocol (paper, "Closed-Loop Phantom Evaluation"),
driven through a control loop whatever is in control (the policy's runtime, or a
mixture of it and the demonstrator in DAgger):

- navigation: forward navigation from the start region until the tip is in a target
  region (the phantom's task: any target, the lung's eight endpoints) or time runs out;
- triggered retraction: forward navigation until a monitor or speech trigger at a
  given fraction of the way (or after `trigger_max_s`), then urgent retraction until
  the tip is back in the start region, within `retract_max_s` of the switch."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from teleop.supervision import MONITOR, SPEECH
from twin.tasks import Mode, TaskMonitor

NAVIGATION, RETRACTION = "navigation", "retraction"
TRIGGER_DATA = {MONITOR: {"origin": "trial", "signal": "spo2", "value": 84.0},
                SPEECH: {"origin": "trial", "utterance": "stop, pull back", "confidence": 0.9}}


@dataclass(frozen=True)
class EpisodeLimits:
    nav_max_s: float = 60.0                # a navigation episode not at the target by then fails
    trigger_max_s: float = 20.0            # the trigger comes at its fraction of the way, or after this long
    retract_max_s: float = 30.0            # a retraction not back at the start by then fails


@dataclass
class EpisodeResult:
    success: bool
    outcome: str
    steps: int
    triggered_at_step: int | None
    switched_at_step: int | None
    wrong_direction_steps: int
    # per step: executed action [3], contact force (N), |bend| (deg), 1 under urgent retraction
    trace: np.ndarray = field(repr=False)


def run_protocol_episode(loop, seed: int, mode: str, trigger: str, trigger_fraction: float,
                         limits: EpisodeLimits = EpisodeLimits(), kind: str | None = None) -> EpisodeResult:
    """Start an episode on the loop's twin with `seed` and drive it to its end."""
    twin = loop.twin
    hz = twin.cfg.physics.control_hz
    obs = loop.start_episode(seed, kind=kind or f"closed_loop_{mode}")
    monitor = TaskMonitor(twin.phantom, cfg=twin.cfg.task)
    st = monitor.update(obs.tip_pos_m, 0.0, Mode.ADVANCE)
    trigger_mm = monitor.trigger_path_mm(st.path_s_mm, trigger_fraction)
    outcome, triggered_at, switched_at = "timeout", None, None
    limit = int(hz * (limits.nav_max_s if mode == NAVIGATION else limits.trigger_max_s + limits.retract_max_s))
    trace = []
    for _ in range(limit):
        obs = loop.step().obs
        trace.append((*obs.action, obs.contact_force_n, float(np.hypot(*obs.bend_deg)), loop.mode == Mode.RETRACT))
        st = monitor.update(obs.tip_pos_m, obs.action[0], loop.mode)
        if mode == NAVIGATION:
            if st.at_target:
                outcome = "reached target"
                break
            continue
        if triggered_at is None and (st.path_s_mm >= trigger_mm or obs.time_s >= limits.trigger_max_s
                                     or st.at_target):
            loop.trigger(trigger, {**TRIGGER_DATA[trigger], "path_mm": round(st.path_s_mm, 1)})
            triggered_at = obs.step
        if switched_at is None and loop.mode == Mode.RETRACT:
            switched_at = obs.step
        if switched_at is not None:
            if st.retracted:
                outcome = "back at start"
                break
            if (obs.step - switched_at) / hz > limits.retract_max_s:
                break
    success = outcome in ("reached target", "back at start")
    loop.end_episode(success=success, outcome=outcome)
    return EpisodeResult(success, outcome, int(obs.step), triggered_at, switched_at, st.wrong_direction_steps,
                         np.asarray(trace, dtype=np.float64).reshape(-1, 6))
