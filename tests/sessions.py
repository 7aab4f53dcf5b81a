"""Helpers to record short sessions inside tests (the demonstrator through the real loop)."""

from __future__ import annotations

from teleop.control_loop import ControlLoop
from teleop.devices.config import DemonstratorDeviceConfig
from teleop.devices.demonstrator import DemonstratorDevice
from teleop.recording import FORWARD, TRIGGERED, EpisodePlan, RecordConfig, run_episode
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter


def record_short(twin, path, plans, max_steps=30, frames=True, **recorder):
    """Record `plans` (EpisodePlan list) into `path` with `twin`; returns the outcomes."""
    cfg = RecorderConfig(frames=frames, **recorder)
    out = []
    with SessionWriter.create(path, SessionMeta.from_twin(twin), cfg) as writer:
        with DemonstratorDevice(DemonstratorDeviceConfig()) as dev:
            loop = ControlLoop(twin, dev, writer=writer, render=frames)
            for plan in plans:
                out.append(run_episode(loop, plan, RecordConfig(max_steps=max_steps).limits(twin.cfg.physics.control_hz)))
    return out


def plan(number, seed, kind=FORWARD, trigger_fraction=0.0, instruction="normal navigation", trigger="monitor"):
    return EpisodePlan(number, seed, kind, instruction, trigger_fraction, trigger)


__all__ = ["record_short", "plan", "FORWARD", "TRIGGERED"]
