"""Scripted input: a JSON file of timed key, axis and button events, fed through the
keyboard and gamepad mappings on the nominal clock (control steps / rate). A human
style run (press W for 3 s, nudge the stick right, press M) reproduces headless.

    {"events": [{"t": 0.0, "key": "w", "down": true},
                {"t": 3.0, "key": "w", "down": false},
                {"t": 1.0, "axis": 3, "value": 0.6},
                {"t": 4.0, "button": 2, "down": true}]}
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from teleop.devices.base import ControlContext, Device, DeviceOutput, register_device
from teleop.devices.config import ScriptConfig
from teleop.devices.gamepad import PadMapping
from teleop.devices.keyboard import KeyMapping
from teleop.errors import DeviceError


def load_script(path: str | Path) -> list[dict]:
    """Events sorted by time (stable), each checked; errors name the event."""
    p = Path(path)
    if not p.is_file():
        raise DeviceError(f"input script {p} does not exist")
    try:
        doc = json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise DeviceError(f"input script {p} is not JSON: {e}") from None
    events = doc.get("events") if isinstance(doc, dict) else doc
    if not isinstance(events, list):
        raise DeviceError(f"input script {p}: expected a list of events or {{\"events\": [...]}}")
    return check_events(events, f"input script {p}")


def check_events(events: list, p: str) -> list[dict]:
    for i, ev in enumerate(events):
        if not isinstance(ev, dict) or not isinstance(ev.get("t"), (int, float)) or ev["t"] < 0:
            raise DeviceError(f"{p}, event {i}: needs a time 't' >= 0 in seconds: {ev!r}")
        kinds = [k for k in ("key", "axis", "button") if k in ev]
        if len(kinds) != 1:
            raise DeviceError(f"{p}, event {i}: needs exactly one of key, axis, button: {ev!r}")
        if kinds[0] == "axis" and not (isinstance(ev.get("value"), (int, float)) and -1 <= ev["value"] <= 1):
            raise DeviceError(f"{p}, event {i}: an axis event needs a value in [-1, 1]: {ev!r}")
        if kinds[0] != "axis" and not isinstance(ev.get("down", True), bool):
            raise DeviceError(f"{p}, event {i}: 'down' must be true or false: {ev!r}")
    return sorted(events, key=lambda ev: ev["t"])


@register_device("script")
class ScriptedDevice(Device):
    def __init__(self, config: ScriptConfig):
        super().__init__(config)
        self.events = load_script(config.path) if config.path else check_events(list(config.events), "input events")
        self.keys = KeyMapping(config.keyboard)
        self.pad = PadMapping(config.gamepad)
        self._next = 0
        self._steps = 0

    @property
    def finished(self) -> bool:
        return self._next >= len(self.events)

    def get_action(self, ctx: ControlContext) -> DeviceOutput:
        now = self._steps / self.config.control_hz
        self._steps += 1
        raised = []
        while self._next < len(self.events) and self.events[self._next]["t"] <= now + 1e-9:
            ev = self.events[self._next]
            self._next += 1
            if "axis" in ev:
                self.pad.axis(int(ev["axis"]), float(ev["value"]))
                continue
            down = ev.get("down", True)
            if "key" in ev:
                hit = self.keys.press(str(ev["key"])) if down else self.keys.release(str(ev["key"]))
            else:
                hit = self.pad.button_down(int(ev["button"])) if down else self.pad.button_up(int(ev["button"]))
            if hit is not None:
                raised.append(hit)
        limit = np.asarray(self.config.keyboard.full_scale_units)
        action = np.clip(self.keys.action() + self.pad.action(), -limit, limit)
        return DeviceOutput(action, raised, self.keys.active or self.pad.active)
