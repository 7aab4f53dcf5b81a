"""What every input device is: one small base class and a registry keyed by the
config's `type` (used by `make_device`). Devices produce `[a_fwd, a_ud, a_lr]` in motor
units, plus control events; the policy's control source implements the same base."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from teleop.errors import DeviceError
from teleop.sessions.events import ControlEvent, Source
from twin.mode import Mode

ACTION_FEATURES = ("a_fwd", "a_ud", "a_lr")     # motor units per control step


@dataclass(frozen=True)
class ControlContext:
    """What the control loop tells a device each step."""

    obs: Any                  # twin.sim.Observation, the latest one
    mode: Mode
    instruction: str
    twin: Any = None          # the twin (for the demonstrator, which knows the centerline)

    def frame(self):
        """The tip-camera frame of `obs`: the one the step rendered, or, when the loop
        renders only on demand, rendered now from the same, unchanged pose."""
        if self.obs.rgb is not None:
            return self.obs.rgb
        if self.twin is None:
            raise DeviceError("no frame: the loop neither rendered one nor has a twin to render it")
        return self.twin.render_frame()


@dataclass
class DeviceOutput:
    action: np.ndarray                                        # [3] motor units
    events: list[ControlEvent] = field(default_factory=list)
    active: bool = False      # the operator is giving input (a takeover while the autopilot drives)
    log: list = field(default_factory=list)   # (LogKind, dict) entries for the session's event log
    label: np.ndarray | None = None   # [3] the demonstrator's action at this state (sessions with labels)
    label_other: np.ndarray | None = None   # [3] ... under the other axial mode
    source: Source | None = None      # who produced this action, where a device mixes sources (DAgger)


class Device(ABC):
    """connect() -> get_action(ctx) per step -> disconnect(); or `with device:`."""

    source: Source = Source.TELEOP
    action_features = ACTION_FEATURES

    def __init__(self, config):
        self.config = config
        self.connected = False

    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        self.connected = False

    def handle_event(self, event) -> None:
        """A pygame event from the window's event pump (devices that need none ignore it)."""

    def start_episode(self, twin) -> None:
        """Called after each `Twin.reset`, before the first get_action of the episode."""

    @abstractmethod
    def get_action(self, ctx: ControlContext) -> DeviceOutput:
        ...

    def after_action(self) -> None:
        """Called once this step's action has gone to the motors, before the twin steps:
        work that need not delay the action (a planner's next request)."""

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.disconnect()


DEVICES: dict[str, type[Device]] = {}


def register_device(type_name: str):
    def deco(cls):
        DEVICES[type_name] = cls
        return cls
    return deco


def make_device(config) -> Device:
    from teleop import devices  # noqa: F401  (imports every device module, filling DEVICES)

    try:
        cls = DEVICES[config.type]
    except KeyError:
        raise DeviceError(f"unknown device type {config.type!r}; known: {sorted(DEVICES)}") from None
    return cls(config)


def step_level(level: int, delta: int, levels: tuple[float, ...]) -> int:
    """The next speed level up (+1) or down (-1), held inside the table."""
    return min(max(level + delta, 0), len(levels) - 1)


def scaled(levels: tuple[float, ...], level: int, full_scale, unit_action: np.ndarray) -> np.ndarray:
    """Unit deflections in [-1, 1] -> motor units at a speed level."""
    return np.asarray(unit_action, dtype=np.float64) * levels[level] * np.asarray(full_scale, dtype=np.float64)
