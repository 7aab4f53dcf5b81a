"""`endolift-twin teleop`: drive the twin from the keyboard, a gamepad or an input
script in the teleop window at the 20 Hz control rate, optionally recording."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from teleop.autopilots import AUTOPILOTS
from teleop.control_loop import ControlLoop
from teleop.devices import make_device
from teleop.devices.config import DeviceConfig, KeyboardConfig
from teleop.sessions.events import ControlEvent
from teleop.sessions.repair import repair_folder
from teleop.pacing import RateKeeper, RateMeter, step_rate
from twin.config import REALTIME_RENDER, RenderMode
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter
from teleop.window import PanelState, TeleopWindow


KEYS_HELP = ("W/S advance/retract, arrows bend\n"
             "Q/E speed, space hold, N new episode\n"
             "M alarm, V speech, F resume forward\n"
             "P hand-off, T takeover, R record, Esc quit")


@dataclass(frozen=True)
class TeleopConfig:
    phantom: str = "colon"
    phantom_seed: int = 0
    seed: int = 0                       # first episode's reset seed (+1 per new episode)
    device: DeviceConfig = field(default_factory=KeyboardConfig)   # keyboard, gamepad or script
    autopilot: str | None = None        # what the hand-off key gives control to: a name in AUTOPILOTS
                                        # ("demonstrator", "policy")
    autopilot_options: dict = field(default_factory=dict)   # passed to its factory (e.g. the checkpoint)
    record: str | None = None           # session file to record into
    steps: int | None = None            # stop after this many control steps
    screenshot: str | None = None       # PNG of the window at the end
    recorder: RecorderConfig = RecorderConfig()
    render_mode: RenderMode = REALTIME_RENDER   # pipelined frames, the rasteriser


def _speed(device) -> str:
    for attr in ("keys", "pad"):
        m = getattr(device, attr, None)
        if m is not None:
            return f"level {m.level + 1}/{len(m.cfg.speed_levels)} ({m.cfg.speed_levels[m.level]:.0%})"
    return "-"


def run_teleop(cfg: TeleopConfig) -> dict:
    import pygame

    from twin.calibration import default_config
    from twin.sim import Twin

    device = make_device(cfg.device)          # a bad input script fails before anything is built
    autopilot, supervisor = None, None
    if cfg.autopilot is not None:
        if cfg.autopilot not in AUTOPILOTS:
            from teleop.errors import DeviceError
            raise DeviceError(f"unknown autopilot {cfg.autopilot!r}; known: {', '.join(sorted(AUTOPILOTS))}")
        autopilot, supervisor = AUTOPILOTS[cfg.autopilot](cfg.autopilot_options)
    twin = Twin(cfg.phantom, cfg.render_mode.applied(default_config()),
                phantom_seed=cfg.phantom_seed)
    writer = None
    window = None
    steps = 0
    try:
        window = TeleopWindow(twin)
        if cfg.record:
            Path(cfg.record).parent.mkdir(parents=True, exist_ok=True)
            repair_folder(Path(cfg.record).parent)          # files a killed session left open for write
            writer = SessionWriter.create(cfg.record, SessionMeta.from_twin(twin, cfg.phantom_seed), cfg.recorder)
        device.connect()
        if autopilot is not None:
            autopilot.connect()
        loop = ControlLoop(twin, device, autopilot=autopilot, writer=writer, supervisor=supervisor)
        seed = cfg.seed
        loop.start_episode(seed)
        pace = RateKeeper(twin.cfg.physics.control_hz)
        rate, walls = RateMeter(), []      # walls: when each step's action went out
        running = True
        while running:
            for ev in pygame.event.get():
                device.handle_event(ev)
                if ev.type == pygame.QUIT:
                    running = False
            info = loop.step()
            walls.append(info.wall_time)
            steps += 1
            for ev in info.caller_events:
                if ev == ControlEvent.QUIT:
                    running = False
                elif ev == ControlEvent.NEW_EPISODE:
                    loop.end_episode(outcome="operator started a new episode")
                    seed += 1
                    loop.start_episode(seed)
                elif ev == ControlEvent.TOGGLE_RECORD and writer is not None:
                    if loop.recording:
                        loop.pause_recording()
                    else:
                        seed += 1
                        loop.resume_recording(seed)
            window.draw(loop, PanelState(twin.phantom.name, rate.tick(), writer.num_steps if writer else 0, cfg.record,
                                         _speed(device), KEYS_HELP))
            if cfg.steps is not None and steps >= cfg.steps:
                running = False
            pace.wait()
        if cfg.screenshot:
            Path(cfg.screenshot).parent.mkdir(parents=True, exist_ok=True)
            window.screenshot(cfg.screenshot)
        if writer is not None and loop.recording:
            loop.end_episode(outcome="session ended")
    finally:
        if writer is not None:
            writer.finalize()
        device.disconnect()
        if autopilot is not None:
            autopilot.disconnect()
        twin.close()
        pygame.display.quit()
    return {"steps": steps, "recorded_steps": writer.num_steps if writer else 0,
            "episodes": writer.num_episodes if writer else 0, "record": cfg.record, "screenshot": cfg.screenshot,
            **step_rate(walls)}
