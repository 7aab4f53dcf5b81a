"""The control loop shared by the teleop window, headless recording and the hand-off demo:

    operator device (or autopilot) -> action -> twin -> observation -> recorder

It owns the active instruction and who is in control. Triggers (a monitor alarm or an
utterance, from a key or a plan) go to the supervisor, which decides the instruction
(`teleop.supervision`); a hand-off gives control to the autopilot (the demonstrator, or
the policy's runtime, implementing `Device`); any operator input while the autopilot drives
is a takeover, and an autopilot that faults hands control back. Every change is logged."""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field

from teleop.devices.base import ControlContext, Device
from teleop.sessions.events import ControlEvent, LogKind, Source
from teleop.instructions import FORWARD_NAVIGATION, mode_of
from teleop.sessions.writer import SessionWriter, StepRow
from teleop.supervision import MONITOR, RESUME, SPEECH, DirectTriggers, Supervisor

# events the loop hands back to its caller (they end episodes or the session)
CALLER_EVENTS = (ControlEvent.NEW_EPISODE, ControlEvent.TOGGLE_RECORD, ControlEvent.QUIT)


@dataclass
class StepInfo:
    obs: object                                   # observation after the step
    source: Source
    human_takeover: bool
    wall_time: float                              # s (Unix time): when the action went to the motors
    caller_events: list[ControlEvent] = field(default_factory=list)


class ControlLoop:
    def __init__(self, twin, operator: Device, *, autopilot: Device | None = None,
                 writer: SessionWriter | None = None, instruction: str = FORWARD_NAVIGATION,
                 render: bool = True, supervisor: Supervisor | None = None):
        self.twin, self.operator, self.autopilot, self.writer = twin, operator, autopilot, writer
        self.supervisor = supervisor or DirectTriggers()
        self.render = render
        self.instruction = instruction
        self.mode = mode_of(instruction)
        self.autopilot_in_control = False
        self.recording = writer is not None
        self.episode_index = -1          # the writer's index of the episode being recorded
        self.obs = None
        self.log_tail: deque[str] = deque(maxlen=6)   # for the status panel
        self._requested = False

    @property
    def source(self) -> Source:
        return self.autopilot.source if self.autopilot_in_control else self.operator.source

    # -- episode ---------------------------------------------------------------------------------
    def start_episode(self, seed: int, options: dict | None = None, kind: str = "teleop",
                      instruction: str | None = None):
        self.obs = self.twin.reset(seed=seed, options=options)
        if instruction is not None:
            self.instruction, self.mode = instruction, mode_of(instruction)
        for dev in (self.operator, self.autopilot):
            if dev is not None:
                dev.start_episode(self.twin)
        self.supervisor.start_episode(self.obs.time_s, self.instruction)
        if self.writer is not None and self.recording:
            self.episode_index = self.writer.begin_episode(
                seed=seed, options=options, kind=kind, target=self.twin.target,
                initial_state=self.twin.get_state(), initial_tip_pos=self.obs.tip_pos_m,
                initial_tip_rest_pos=self.obs.tip_rest_m)
            self._log(LogKind.INSTRUCTION, {"instruction": self.instruction, "mode": self.mode.value,
                                            "reason": "episode start"})
        self._note(f"episode start (seed {seed}, target {self.twin.target})")
        return self.obs

    def end_episode(self, **data) -> None:
        self._log(LogKind.EPISODE_END, {"episode": self.episode_index, "steps": self.obs.step, **data})
        self._note(f"episode end {data}" if data else "episode end")

    def pause_recording(self) -> None:
        if self.recording:
            self.end_episode(outcome="recording paused")
            self._log(LogKind.RECORDING, {"recording": False})
            self.recording = False

    def resume_recording(self, seed: int):
        """Every recorded episode starts from a reset, so resuming starts a new one."""
        self.recording = True
        self._log(LogKind.RECORDING, {"recording": True})
        return self.start_episode(seed)

    # -- instruction and control ---------------------------------------------------------------------
    def set_instruction(self, instruction: str, reason: str, **data) -> None:
        if instruction == self.instruction:
            return
        self.instruction, self.mode = instruction, mode_of(instruction)
        self._log(LogKind.INSTRUCTION, {"instruction": instruction, "mode": self.mode.value, "reason": reason, **data})
        self._note(f"instruction -> {instruction} ({reason})")

    def trigger(self, what: str, data: dict | None = None) -> None:
        """A trigger raised now (MONITOR, SPEECH or RESUME from `teleop.supervision`); the
        supervisor decides, at the latest on the next step, what the instruction becomes."""
        self.supervisor.request(what, data or {}, self.obs.time_s)
        self._requested = True
        self._note(f"{what} request")

    def _supervise(self) -> None:
        self._requested = False
        upd = self.supervisor.update(self.obs.time_s)
        for kind, data in upd.log:
            self._log(kind, data)
        if upd.instruction is not None:
            self.set_instruction(upd.instruction, upd.reason, **upd.data)

    def _handle(self, event: ControlEvent) -> bool:
        """Returns whether this event was a takeover."""
        if event == ControlEvent.MONITOR_ALARM:
            self.trigger(MONITOR, {"origin": "operator key", "alarm": "simulated physiology alarm"})
        elif event == ControlEvent.SPEECH:
            self.trigger(SPEECH, {"origin": "operator key", "utterance": "stop, pull back"})
        elif event == ControlEvent.RESUME_FORWARD:
            self.trigger(RESUME, {"origin": "operator key", "utterance": "keep going forward"})
        elif event == ControlEvent.HANDOFF:
            if self.autopilot is None:
                self._log(LogKind.NOTE, {"message": "hand-off asked, but no policy control source is plugged in"})
                self._note("hand-off: no policy loaded")
            elif not self.autopilot_in_control:
                self.autopilot_in_control = True
                self._log(LogKind.HANDOFF, {"to": self.autopilot.source.value})
                self._note(f"hand-off to {self.autopilot.source.value}")
        elif event == ControlEvent.TAKEOVER:
            return self._take_over("takeover key")
        return False

    def _take_over(self, how: str) -> bool:
        if not self.autopilot_in_control:
            return False
        self.autopilot_in_control = False
        self._log(LogKind.TAKEOVER, {"how": how})
        self._note(f"takeover ({how})")
        return True

    def _device_log(self, out) -> None:
        """A control source's own entries (the runtime's interventions, faults, notes)."""
        for kind, data in out.log:
            self._log(kind, data)
            if kind in (LogKind.FAULT, LogKind.INTERVENTION):
                self._note(f"{kind.value}: {data.get('message', '')}")

    def _autopilot_output(self, ctx: ControlContext):
        out = self.autopilot.get_action(ctx)
        self._device_log(out)
        if ControlEvent.RELEASE in out.events:     # a faulted autopilot: control goes back, not a takeover
            self.autopilot_in_control = False
            self._log(LogKind.RELEASE, {"to": self.operator.source.value})
            self._note(f"{self.autopilot.source.value} released control to the operator")
        return out

    # -- one control step --------------------------------------------------------------------------
    def step(self) -> StepInfo:
        before = self.obs
        self._supervise()                      # requests made between steps, and detection
        ctx = ControlContext(before, self.mode, self.instruction, self.twin)
        out = self.operator.get_action(ctx)
        self._device_log(out)
        takeover, caller = False, []
        for ev in out.events:
            if ev in CALLER_EVENTS:
                caller.append(ev)
            else:
                takeover |= self._handle(ev)
        if self.autopilot_in_control and out.active:
            takeover |= self._take_over("operator input")
        if self._requested:                    # a trigger key this step acts before the autopilot's action
            self._supervise()
        ctx = ControlContext(before, self.mode, self.instruction, self.twin)   # after any switch
        source = self.source                   # (an autopilot that faults this step still made its action)
        if self.autopilot_in_control:
            out = self._autopilot_output(ctx)
        source = out.source or source
        action = out.action
        wall = time.time()                     # when the action goes to the motors
        if self.autopilot_in_control:
            self.autopilot.after_action()
        after = self.twin.step(action, render=self.render)
        if self.writer is not None and self.recording:
            row = StepRow.from_step(before, after, action=action, state=self.twin.get_state(),
                                    episode_index=self.episode_index, instruction=self.instruction, mode=self.mode,
                                    source=source, human_takeover=takeover, wall_time=wall)
            row.label, row.label_other = out.label, out.label_other
            self.writer.append(row)
        self.obs = after
        return StepInfo(after, source, takeover, wall, caller)

    def _log(self, kind: LogKind, data: dict) -> None:
        if self.writer is not None and self.recording:
            self.writer.log(kind, data)

    def _note(self, text: str) -> None:
        self.log_tail.append(f"{self.obs.time_s:6.2f}s {text}" if self.obs is not None else text)
