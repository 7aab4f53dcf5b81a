"""The external trigger supervisor (paper: "External Trigger Supervisor and Instruction
Switching"). A threshold monitor on simulated vital signs and the two-stage speech path
produce discrete events; the supervisor turns them into one of the two canonical
instructions and nothing else reaches the policy. Normal operation is forward
navigation; an urgent monitor or speech event selects urgent retraction at once;
forward navigation resumes only on a high-confidence KEEP_FORWARD followed, inside a
finite confirmation window, by normalized physiology. Every event and decision goes
to the session's event log with its session time (`time_s`) and, for triggers, the
time the cause began (`onset_s`), so the trigger -> switch latency can be read back."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from endolift.supervisor.physiology import UNITS, Abnormality, ThresholdMonitor, VitalsConfig, VitalSigns
from endolift.supervisor.speech import (KEEP_FORWARD, URGENT, Hypothesis, SpeechConfig, Utterance, keep_forward_intent,
                             speech_units, transcribe, urgent_intent)
from teleop.sessions.events import LogKind
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION
from teleop.supervision import MONITOR, RESUME, SPEECH, Supervisor, SupervisorUpdate

# what a trigger request stands for in the simulation (an alarm key: a desaturation)
ALARM_SIGNAL, ALARM_VALUE, ALARM_RAMP_S, ALARM_HOLD_S, ALARM_RECOVER_S = "spo2", 84.0, 0.5, 4.0, 1.5
KEY_URGENT_UTTERANCE = "stop, pull back"
KEY_RESUME_UTTERANCE = "keep going forward"


@dataclass(frozen=True)
class SupervisorConfig:
    vitals: VitalsConfig = field(default_factory=VitalsConfig)
    speech: SpeechConfig = field(default_factory=SpeechConfig)
    confirm_window_s: float = 4.0    # KEEP_FORWARD -> normalized physiology must follow within this


@dataclass(frozen=True)
class Scenario:
    """Scripted causes, in session seconds."""

    abnormalities: tuple[Abnormality, ...] = ()
    utterances: tuple[Utterance, ...] = ()


@dataclass
class _Heard:
    utt: Utterance
    hyp: Hypothesis | None = None     # what the ASR makes of it (one draw of the channel noise)
    partial_done: bool = False
    final_done: bool = False


class TriggerSupervisor(Supervisor):
    def __init__(self, cfg: SupervisorConfig | None = None, scenario: Scenario | None = None, seed: int = 0):
        self.cfg = cfg or SupervisorConfig()
        self.scenario = scenario or Scenario()
        self.seed = seed
        self.trace: list[dict] = []      # every vitals sample (for plots; never for the policy)

    def start_episode(self, time_s: float, instruction: str) -> None:
        self.vitals = VitalSigns(self.cfg.vitals, self.scenario.abnormalities, seed=self.seed)
        self.monitor = ThresholdMonitor(self.cfg.vitals)
        self.rng = np.random.default_rng(self.seed + 1)
        self.heard = [_Heard(u) for u in self.scenario.utterances]
        self.instruction = instruction
        self.confirm_until: float | None = None
        self.trace = []

    # -- causes ----------------------------------------------------------------------------------
    def request(self, what: str, data: dict, time_s: float) -> None:
        if what == MONITOR:       # the request says which sign goes where; the monitor must still detect it
            self.vitals.inject(Abnormality(data.get("signal", ALARM_SIGNAL), time_s, float(data.get("value", ALARM_VALUE)),
                                           ALARM_RAMP_S, ALARM_HOLD_S, ALARM_RECOVER_S))
        elif what in (SPEECH, RESUME):
            text = data.get("utterance") or (KEY_URGENT_UTTERANCE if what == SPEECH else KEY_RESUME_UTTERANCE)
            self.heard.append(_Heard(Utterance(time_s, text, float(data.get("confidence", 0.95)))))
        else:
            raise ValueError(f"unknown trigger request {what!r}")

    # -- decisions -------------------------------------------------------------------------------
    def update(self, time_s: float) -> SupervisorUpdate:
        out = SupervisorUpdate()
        values = self.vitals.sample(time_s)
        reading = self.monitor.update(time_s, values)
        if not self.trace or self.trace[-1]["time_s"] != time_s:      # one trace row per step
            self.trace.append({"time_s": time_s, **values, "instruction": self.instruction})
        if reading.alarm:
            onset = max((a.start_s for a in self.vitals.abnormalities      # the excursion in progress
                         if a.signal in reading.abnormal and a.weight(time_s) > 0), default=time_s)
            desc = ", ".join(f"{s} {values[s]:.1f} {UNITS[s]}" for s in reading.abnormal)
            out.log.append((LogKind.MONITOR, {"alarm": desc, "signals": list(reading.abnormal),
                                              "values": {k: round(v, 2) for k, v in values.items()},
                                              "time_s": time_s, "onset_s": onset}))
            self._urgent(out, f"monitor alarm: {desc}", time_s, onset)
        for h in self.heard:
            self._listen(h, time_s, out)
        if self.confirm_until is not None:
            if self.instruction != URGENT_RETRACTION:
                self.confirm_until = None
            elif reading.normalized:
                self.confirm_until = None
                out.log.append((LogKind.SUPERVISOR, {"decision": "resume", "time_s": time_s,
                                                     "why": "KEEP_FORWARD confirmed and physiology normalized"}))
                self._switch(out, FORWARD_NAVIGATION, "KEEP_FORWARD confirmed, physiology normalized", time_s, None)
            elif time_s > self.confirm_until:
                self.confirm_until = None
                out.log.append((LogKind.SUPERVISOR, {"decision": "resume rejected", "time_s": time_s,
                                                     "why": "physiology not normalized inside the confirmation window"}))
        return out

    def _listen(self, h: _Heard, t: float, out: SupervisorUpdate) -> None:
        if h.partial_done and h.final_done:
            return
        cfg = self.cfg.speech
        u = h.utt
        if h.hyp is None:
            h.hyp = transcribe(u, cfg, self.rng)
        units = speech_units(h.hyp.heard)
        spoken = int(np.floor((t - u.t_s - cfg.partial_latency_s) / cfg.seconds_per_unit + 1e-9)) + 1
        if not h.partial_done and spoken >= 1:                  # stage 1: fast, high recall, word by word
            h.partial_done = spoken >= len(units)
            partial = Hypothesis(" ".join(units[:spoken]), h.hyp.confidence)
            hit, phrase, score = urgent_intent(partial, cfg)
            if hit:
                h.partial_done = h.final_done = True    # urgent speech is acted on once, from the partial
                out.log.append((LogKind.SPEECH, {"intent": URGENT, "stage": 1, "said": u.text, "heard": partial.heard,
                                                 "confidence": round(partial.confidence, 3), "phrase": phrase,
                                                 "match": round(score, 3), "time_s": t, "onset_s": u.t_s}))
                self._urgent(out, f"speech: {partial.heard!r}", t, u.t_s)
        if not h.final_done and t >= u.t_s + u.duration_s(cfg) + cfg.final_latency_s:   # stage 2: strict
            h.final_done = True
            hyp = h.hyp
            ok, phrase, score = keep_forward_intent(hyp, cfg)
            entry = {"stage": 2, "said": u.text, "heard": hyp.heard, "confidence": round(hyp.confidence, 3),
                     "phrase": phrase, "match": round(score, 3), "time_s": t, "onset_s": u.t_s}
            if ok and self.instruction == URGENT_RETRACTION:
                self.confirm_until = t + self.cfg.confirm_window_s
                out.log.append((LogKind.SPEECH, {**entry, "intent": KEEP_FORWARD,
                                                 "confirm_until_s": self.confirm_until}))
            else:
                out.log.append((LogKind.SPEECH, {**entry, "intent": "ignored",
                                                 "why": "not a confident KEEP_FORWARD" if not ok else
                                                 "already navigating forward"}))

    def _urgent(self, out: SupervisorUpdate, why: str, t: float, onset: float) -> None:
        self.confirm_until = None         # an urgent event cancels a pending resume
        if self.instruction == URGENT_RETRACTION:
            out.log.append((LogKind.SUPERVISOR, {"decision": "keep urgent retraction", "why": why, "time_s": t}))
            return
        self._switch(out, URGENT_RETRACTION, why, t, onset)

    def _switch(self, out: SupervisorUpdate, instruction: str, why: str, t: float, onset: float | None) -> None:
        self.instruction = instruction
        out.instruction, out.reason = instruction, why
        out.data = {"time_s": t} if onset is None else {"time_s": t, "onset_s": onset,
                                                         "trigger_to_switch_ms": round((t - onset) * 1e3, 1)}
