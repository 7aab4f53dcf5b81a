"""Gamepad through pygame's joystick API: sticks drive, buttons raise events (see
GamepadConfig). Axis and button state is tracked from JOY* events, so injected
events drive it exactly like a real pad."""

from __future__ import annotations

import numpy as np

from teleop.devices.base import ControlContext, Device, DeviceOutput, register_device, scaled, step_level
from teleop.devices.config import GamepadConfig
from teleop.errors import DeviceError
from teleop.sessions.events import ControlEvent

_BUTTON_EVENTS = ("monitor_alarm", "speech", "resume_forward", "handoff", "takeover", "new_episode")


def dead_zone(v: float, dz: float) -> float:
    """0 inside the dead zone, then rescaled so the stick still reaches +-1."""
    if abs(v) <= dz:
        return 0.0
    return float(np.sign(v) * (abs(v) - dz) / (1.0 - dz))


class PadMapping:
    """Axis values and button presses -> action and events."""

    def __init__(self, cfg: GamepadConfig):
        self.cfg = cfg
        self.axes: dict[int, float] = {}
        self.held: set[int] = set()
        self.level = cfg.initial_level
        self._events = {getattr(cfg, f"button_{n}"): ControlEvent(n) for n in _BUTTON_EVENTS}

    def axis(self, index: int, value: float) -> None:
        self.axes[index] = float(value)

    def button_down(self, button: int) -> ControlEvent | None:
        self.held.add(button)
        c = self.cfg
        if button in (c.button_speed_up, c.button_speed_down):
            self.level = step_level(self.level, 1 if button == c.button_speed_up else -1, c.speed_levels)
        return self._events.get(button)

    def button_up(self, button: int) -> None:
        self.held.discard(button)

    def _unit(self) -> np.ndarray:
        c = self.cfg

        def read(i, invert):
            v = dead_zone(self.axes.get(i, 0.0), c.dead_zone)
            return -v if invert else v
        return np.array([read(c.axis_axial, c.invert_axial), read(c.axis_ud, c.invert_ud),
                         read(c.axis_lr, c.invert_lr)])

    def action(self) -> np.ndarray:
        c = self.cfg
        if c.button_hold in self.held:
            return np.zeros(3)
        return scaled(c.speed_levels, self.level, c.full_scale_units, self._unit())

    @property
    def active(self) -> bool:
        return bool(np.any(self._unit() != 0.0)) or self.cfg.button_hold in self.held


@register_device("gamepad")
class GamepadDevice(Device):
    def __init__(self, config: GamepadConfig):
        super().__init__(config)
        self.pad = PadMapping(config)
        self._pending: list[ControlEvent] = []
        self._joystick = None

    def connect(self) -> None:
        import pygame

        pygame.joystick.init()
        n = pygame.joystick.get_count()
        if not 0 <= self.config.joystick_index < n:
            raise DeviceError(f"no gamepad at index {self.config.joystick_index} (pygame sees {n}); "
                              "plug one in or use --device keyboard")
        self._joystick = pygame.joystick.Joystick(self.config.joystick_index)
        self.name = self._joystick.get_name()
        super().connect()

    def handle_event(self, event) -> None:
        import pygame

        if getattr(event, "instance_id", self._instance()) != self._instance():
            return       # another pad
        if event.type == pygame.JOYAXISMOTION:
            self.pad.axis(event.axis, event.value)
        elif event.type == pygame.JOYBUTTONDOWN:
            ev = self.pad.button_down(event.button)
            if ev is not None:
                self._pending.append(ev)
        elif event.type == pygame.JOYBUTTONUP:
            self.pad.button_up(event.button)

    def _instance(self):
        return self._joystick.get_instance_id() if self._joystick is not None else None

    def get_action(self, ctx: ControlContext) -> DeviceOutput:
        events, self._pending = self._pending, []
        return DeviceOutput(self.pad.action(), events, self.pad.active)

    def disconnect(self) -> None:
        self._joystick = None
        super().disconnect()
