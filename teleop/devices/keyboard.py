"""Keyboard: held keys drive the scope (see KeyboardConfig for the map). The key state
is tracked from KEYDOWN/KEYUP events, so injected events drive it the same way as a
real keyboard (tests post them under SDL's dummy video driver)."""

from __future__ import annotations

import numpy as np

from teleop.devices.base import ControlContext, Device, DeviceOutput, register_device, scaled, step_level
from teleop.devices.config import KeyboardConfig
from teleop.sessions.events import ControlEvent

_TRIGGERS = ("monitor_alarm", "speech", "resume_forward", "handoff", "takeover", "new_episode", "toggle_record",
             "quit")


class KeyMapping:
    """Key names -> action and events, independent of where the keys come from."""

    def __init__(self, cfg: KeyboardConfig):
        self.cfg = cfg
        self.pressed: set[str] = set()
        self.level = cfg.initial_level
        self._events = {getattr(cfg, name): ControlEvent(name) for name in _TRIGGERS}
        self._drive = {cfg.advance, cfg.retract, cfg.bend_up, cfg.bend_down, cfg.bend_left, cfg.bend_right}

    def press(self, key: str) -> ControlEvent | None:
        self.pressed.add(key)
        c = self.cfg
        if key in (c.speed_up, c.speed_down):
            self.level = step_level(self.level, 1 if key == c.speed_up else -1, c.speed_levels)
        return self._events.get(key)

    def release(self, key: str) -> None:
        self.pressed.discard(key)

    def action(self) -> np.ndarray:
        c, p = self.cfg, self.pressed
        if c.hold in p:
            return np.zeros(3)
        unit = np.array([float(c.retract in p) - float(c.advance in p),     # a_fwd < 0 advances
                         float(c.bend_up in p) - float(c.bend_down in p),
                         float(c.bend_right in p) - float(c.bend_left in p)])
        return scaled(c.speed_levels, self.level, c.full_scale_units, unit)

    @property
    def active(self) -> bool:
        return bool(self.pressed & (self._drive | {self.cfg.hold}))


@register_device("keyboard")
class KeyboardDevice(Device):
    def __init__(self, config: KeyboardConfig):
        super().__init__(config)
        self.keys = KeyMapping(config)
        self._pending: list[ControlEvent] = []

    def connect(self) -> None:
        import pygame

        pygame.display.init()     # the window owns the display; keys arrive through handle_event
        super().connect()

    def handle_event(self, event) -> None:
        import pygame

        if event.type == pygame.KEYDOWN:
            ev = self.keys.press(pygame.key.name(event.key))
            if ev is not None:
                self._pending.append(ev)
        elif event.type == pygame.KEYUP:
            self.keys.release(pygame.key.name(event.key))
        elif event.type == pygame.QUIT:
            self._pending.append(ControlEvent.QUIT)

    def get_action(self, ctx: ControlContext) -> DeviceOutput:
        events, self._pending = self._pending, []
        return DeviceOutput(self.keys.action(), events, self.keys.active)
