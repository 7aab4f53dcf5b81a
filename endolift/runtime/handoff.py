"""`endolift-twin handoff`: the app's main job. A scripted operator advances the scope and
hands off to EndoLIFT under `forward navigation`; after some seconds of autonomous
navigation a simulated physiology alarm (or an urgent utterance) reaches the trigger
supervisor, which switches to `urgent retraction`, and the policy retracts to the start
region. With several triggers, the scene then asks to keep going forward (KEEP_FORWARD
plus normalized physiology), the policy navigates again, and the next trigger fires.

Everything is recorded to one session; the ex-vivo table is computed from that file
(`endolift.trigger_report`), and the tip-view video and a timeline are drawn from it."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from endolift.runtime.policy_runtime import LOCKSTEP, PROCESS, PolicyRuntime, RuntimeConfig
from endolift.supervisor.trigger_supervisor import SupervisorConfig, TriggerSupervisor
from teleop.control_loop import ControlLoop
from teleop.devices.config import ScriptConfig
from teleop.devices.script import ScriptedDevice
from teleop.errors import SessionError
from teleop.pacing import RateKeeper, RateMeter
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter
from teleop.supervision import MONITOR, RESUME, SPEECH
from twin.config import REALTIME_RENDER, RenderMode
from twin.tasks import Mode, TaskMonitor


@dataclass(frozen=True)
class TriggerPlan:
    """One urgent event of the scenario, `after_s` seconds into autonomous navigation."""

    kind: str                          # MONITOR or SPEECH
    after_s: float
    signal: str = "spo2"               # MONITOR: the vital sign that goes abnormal ...
    value: float = 84.0                # ... to this level
    utterance: str = ""                # SPEECH: what is said
    confidence: float = 0.9


# 4 s of autonomous navigation reach about 170 mm in the colon; deeper retractions are
# where the shipped policy's bending wedges the tip (docs/experiments.md)
DEFAULT_TRIGGERS = (TriggerPlan(MONITOR, 4.0, signal="spo2", value=84.0),
                    TriggerPlan(SPEECH, 4.0, utterance="停！快后退", confidence=0.85))


@dataclass(frozen=True)
class HandoffConfig:
    phantom: str = "colon"
    phantom_seed: int = 0
    seed: int = 0                          # reset seed (target, start pose) and the supervisor's noise
    operator_s: float = 2.5                # the operator holds W this long, then presses P
    triggers: tuple[TriggerPlan, ...] = DEFAULT_TRIGGERS
    resume_utterance: str = "keep going forward"
    resume_after_s: float = 1.0            # back at start -> the resume request
    retract_timeout_s: float = 30.0        # a retraction not back at start by then fails
    max_s: float = 100.0                   # the whole scenario, session seconds
    realtime: bool = True                  # hold 20 Hz on the wall clock (inference in its own process)
    render_mode: RenderMode = REALTIME_RENDER   # pipelined frames, the rasteriser
    runtime: RuntimeConfig = field(default_factory=RuntimeConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    recorder: RecorderConfig = RecorderConfig()


def _operator_events(cfg: HandoffConfig) -> tuple[dict, ...]:
    t = cfg.operator_s
    return ({"t": 0.0, "key": "w", "down": True}, {"t": t, "key": "w", "down": False},
            {"t": t + 0.05, "key": "p", "down": True}, {"t": t + 0.1, "key": "p", "down": False})


class _Director:
    """The scene around the scope: fires the planned triggers and resume requests from
    what it sees (time under autonomous navigation, tip back at start), and notes each
    retraction's outcome. It talks to the loop only through `trigger`."""

    def __init__(self, cfg: HandoffConfig, loop: ControlLoop, monitor: TaskMonitor):
        self.cfg, self.loop, self.monitor = cfg, loop, monitor
        self.phase, self.since, self.next_trigger = "operator", 0.0, 0
        self.retractions: list[dict] = []
        self.ended: str | None = None
        self.asked_at: float | None = None      # when the last resume request was made
        self.handoff_step: int | None = None    # session row of the first policy step
        self.start_mm = 0.0                     # path position when the retraction began

    def after_step(self, obs) -> None:
        t, loop, cfg = obs.time_s, self.loop, self.cfg
        status = self.monitor.update(obs.tip_rest_m, obs.action[0], loop.mode)
        if self.phase != "operator" and not loop.autopilot_in_control:
            self.ended = "control went back to the operator"
        elif self.phase == "operator" and loop.autopilot_in_control:
            self.phase, self.since, self.handoff_step = "navigate", t, obs.step - 1
        elif self.phase == "navigate" and (t - self.since >= cfg.triggers[self.next_trigger].after_s
                                           or status.at_target):
            plan = cfg.triggers[self.next_trigger]
            data = ({"origin": "scenario", "signal": plan.signal, "value": plan.value} if plan.kind == MONITOR
                    else {"origin": "scenario", "utterance": plan.utterance, "confidence": plan.confidence})
            loop.trigger(plan.kind, {**data, "path_mm": round(status.path_s_mm, 1)})
            self.phase, self.since = "triggered", t
        elif self.phase == "triggered" and loop.mode == Mode.RETRACT:
            self.phase, self.since = "retract", t
            self.start_mm = status.path_s_mm
        elif self.phase == "triggered" and t - self.since > cfg.retract_timeout_s:
            self.ended = "the trigger never switched the instruction"
        elif self.phase == "retract":
            back, late = status.retracted, t - self.since > cfg.retract_timeout_s
            if back or late:
                plan = cfg.triggers[self.next_trigger]
                self.retractions.append({"trigger": plan.kind, "retracted": bool(back),
                                         "retract_s": round(t - self.since, 2), "from_path_mm": round(self.start_mm, 1)})
                self.next_trigger += 1
                if late:
                    self.ended = "retraction did not reach the start region in time"
                elif self.next_trigger == len(cfg.triggers):
                    self.ended = "all planned retractions done"
                else:
                    self.phase, self.since = "resume", t
        elif self.phase == "resume" and loop.mode == Mode.ADVANCE:
            self.phase, self.since, self.asked_at = "navigate", t, None
        elif self.phase == "resume" and t - self.since >= cfg.resume_after_s and (
                self.asked_at is None or t - self.asked_at > cfg.supervisor.confirm_window_s + 2.0):
            # first request, or the last was rejected (physiology not yet normal): ask (again)
            loop.trigger(RESUME, {"origin": "scenario", "utterance": cfg.resume_utterance, "confidence": 0.95})
            self.asked_at = t
        if t >= cfg.max_s and self.ended is None:
            self.ended = "scenario time limit"


def run_handoff(cfg: HandoffConfig, policy, out_dir: str | Path, *, window: bool = False,
                progress=None) -> dict:
    """Run the scenario; write handoff.h5, handoff_report.json and vitals.csv. Returns
    the report (the pictures are drawn from the session afterwards)."""
    from twin.calibration import default_config
    from twin.sim import Twin

    out = Path(out_dir)
    session = out / "handoff.h5"
    if session.exists():
        raise SessionError(f"{session} exists; refusing to overwrite a recording (use another --out)")
    out.mkdir(parents=True, exist_ok=True)
    runtime_cfg = replace(cfg.runtime, inference=PROCESS if cfg.realtime else LOCKSTEP)
    supervisor = TriggerSupervisor(cfg.supervisor, seed=cfg.seed)
    operator = ScriptedDevice(ScriptConfig(events=_operator_events(cfg)))
    runtime = PolicyRuntime(policy, runtime_cfg)
    view = None
    twin_cfg = cfg.render_mode.applied(default_config())
    with Twin(cfg.phantom, twin_cfg, phantom_seed=cfg.phantom_seed) as twin:
        writer = SessionWriter.create(session, SessionMeta.from_twin(twin, cfg.phantom_seed), cfg.recorder)
        try:
            operator.connect()
            runtime.connect()
            loop = ControlLoop(twin, operator, autopilot=runtime, writer=writer, supervisor=supervisor)
            obs = loop.start_episode(cfg.seed, kind="handoff")
            director = _Director(cfg, loop, TaskMonitor(twin.phantom, cfg=twin.cfg.task))
            if window:
                from teleop.window import PanelState, TeleopWindow
                view = TeleopWindow(twin, title="EndoLIFT hand-off")
            pace, rate = RateKeeper(twin.cfg.physics.control_hz), RateMeter()
            while director.ended is None:
                obs = loop.step().obs
                director.after_step(obs)
                if progress is not None:
                    progress(obs, director.phase)
                if view is not None:
                    if view.closed():
                        director.ended = "window closed"
                    view.draw(loop, PanelState(twin.phantom.name, rate.tick(), writer.num_steps, str(session), "-",
                                               "scripted operator, EndoLIFT autopilot"))
                if cfg.realtime:
                    pace.wait()
            loop.end_episode(success=all(r["retracted"] for r in director.retractions)
                             and len(director.retractions) == len(cfg.triggers),
                             outcome=director.ended, retractions=director.retractions)
        finally:
            writer.finalize()
            runtime.disconnect()
            operator.disconnect()
            if view is not None:
                import pygame
                pygame.display.quit()
    with (out / "vitals.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(supervisor.trace[0]))
        w.writeheader()
        w.writerows(supervisor.trace)
    from endolift.runtime.trigger_report import trigger_report

    report = trigger_report(session)
    inf = sorted(runtime.stats["inference_s"])
    report.update(outcome=director.ended, phantom=cfg.phantom, seed=cfg.seed, session=str(session),
                  handoff_step=director.handoff_step,
                  realtime=cfg.realtime, plans=runtime.stats["plans"],
                  chunk_exhausted_steps=runtime.stats["exhausted_steps"],
                  inference_ms_p50=1e3 * inf[len(inf) // 2] if inf else None,
                  inference_ms_max=1e3 * inf[-1] if inf else None,
                  config=json.loads(json.dumps(asdict(cfg), default=str)))
    (out / "handoff_report.json").write_text(json.dumps(report, indent=2, ensure_ascii=False))
    return report


def handoff_rows(report: dict) -> list[int]:
    """Session rows worth a picture: the operator's last step, then around the first
    switch to urgent retraction (two before, the switch, 1 s and 3 s after)."""
    n = report["control_steps"]
    if not report["switches"]:
        return sorted({0, n // 3, 2 * n // 3, n - 1})
    k = report["switches"][0]["step"]
    rows = [max((report.get("handoff_step") or 0) - 1, 0), max(k - 2, 0), max(k - 1, 0), k, k + 20, k + 60]
    return sorted({min(r, n - 1) for r in rows})
