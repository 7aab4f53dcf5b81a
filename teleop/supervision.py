"""Where urgent events meet the control loop. The loop asks its supervisor, once per
control step and before any action is chosen, which instruction is in force; triggers
raised by a key or a recording plan are handed to it as requests. The instruction is
the only thing that reaches the policy: physiology and speech stay on this side.

`DirectTriggers` is the plain rule (a trigger switches at once, F resumes at once);
the EndoLIFT trigger supervisor (`endolift.supervisor`) implements the same base with
a simulated monitor and speech path in front of the decision."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from teleop.sessions.events import LogKind
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION

# what a trigger request can ask for
MONITOR, SPEECH, RESUME = "monitor", "speech", "resume"


@dataclass
class SupervisorUpdate:
    log: list[tuple[LogKind, dict]] = field(default_factory=list)   # entries for the event log
    instruction: str | None = None          # switch to this instruction (None: keep)
    reason: str = ""
    data: dict = field(default_factory=dict)  # logged with the instruction change (times, latency)


class Supervisor(ABC):
    @abstractmethod
    def start_episode(self, time_s: float, instruction: str) -> None:
        """A new episode begins under `instruction` at session time `time_s`."""

    @abstractmethod
    def request(self, what: str, data: dict, time_s: float) -> None:
        """A trigger raised outside the supervisor (a key, a script, a recording plan):
        MONITOR (a physiology alarm), SPEECH (an urgent utterance) or RESUME."""

    @abstractmethod
    def update(self, time_s: float) -> SupervisorUpdate:
        """Advance to `time_s` (once per control step) and say what changed."""


class DirectTriggers(Supervisor):
    """No detection stage: a monitor or speech trigger switches to urgent retraction on
    the next step, a resume request switches back."""

    def __init__(self):
        self._pending: list[tuple[str, dict, float]] = []

    def start_episode(self, time_s: float, instruction: str) -> None:
        self._pending.clear()

    def request(self, what: str, data: dict, time_s: float) -> None:
        self._pending.append((what, data, time_s))

    def update(self, time_s: float) -> SupervisorUpdate:
        out = SupervisorUpdate()
        for what, data, t in self._pending:
            if what == RESUME:
                out.instruction, out.reason = FORWARD_NAVIGATION, "operator resumed forward navigation"
            else:
                out.log.append((LogKind(what), {**data, "time_s": t, "onset_s": t}))
                out.instruction, out.reason = URGENT_RETRACTION, f"{what} trigger"
            out.data = {"time_s": time_s, "onset_s": t, "trigger_to_switch_ms": round((time_s - t) * 1e3, 1)}
        self._pending.clear()
        return out
