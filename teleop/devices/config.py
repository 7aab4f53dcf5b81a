"""Device configurations: plain dataclasses, importable without pygame. Each has a
`type`, the key of the device registry (`teleop.devices.make_device`).

Action units: motor units per 20 Hz control step, `[a_fwd, a_ud, a_lr]`, a_fwd < 0
advances. A full deflection at speed level 1.0 commands `full_scale_units`."""

from __future__ import annotations

from dataclasses import dataclass, field

from twin.config import DemonstratorConfig

FULL_SCALE = (60.0, 150.0, 150.0)        # the motor limits per step


@dataclass(frozen=True)
class KeyboardConfig:
    """Keys by pygame name (`pygame.key.name`). Held keys drive; speed keys step
    through `speed_levels` (fractions of full scale); the hold key zeroes the action
    while held. Trigger keys raise control events."""

    type: str = "keyboard"
    advance: str = "w"
    retract: str = "s"
    bend_up: str = "up"
    bend_down: str = "down"
    bend_left: str = "left"
    bend_right: str = "right"
    hold: str = "space"
    speed_down: str = "q"
    speed_up: str = "e"
    speed_levels: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    initial_level: int = 1
    full_scale_units: tuple[float, float, float] = FULL_SCALE
    # reserved for the trigger supervisor and the policy hand-off
    monitor_alarm: str = "m"
    speech: str = "v"
    resume_forward: str = "f"
    handoff: str = "p"
    takeover: str = "t"
    new_episode: str = "n"
    toggle_record: str = "r"
    quit: str = "escape"


@dataclass(frozen=True)
class GamepadConfig:
    """Axes and buttons by pygame joystick index (defaults: an Xbox-layout pad under
    SDL). Stick up reads negative in SDL, so pushing the axial stick up advances."""

    type: str = "gamepad"
    joystick_index: int = 0
    axis_axial: int = 1            # left stick Y: up advances (a_fwd < 0)
    axis_ud: int = 4               # right stick Y: up bends up
    axis_lr: int = 3               # right stick X: right bends right
    invert_axial: bool = False
    invert_ud: bool = True         # SDL: up is negative; a_ud > 0 is up
    invert_lr: bool = False
    dead_zone: float = 0.12        # |axis| below this reads 0; the rest is rescaled to 0..1
    speed_levels: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0)
    initial_level: int = 1
    full_scale_units: tuple[float, float, float] = FULL_SCALE
    button_hold: int = 0           # A
    button_takeover: int = 1       # B
    button_monitor_alarm: int = 2  # X
    button_speech: int = 3         # Y
    button_speed_down: int = 4     # LB
    button_speed_up: int = 5       # RB
    button_new_episode: int = 6    # Back
    button_handoff: int = 7        # Start
    button_resume_forward: int = 8  # Guide / left stick press on some pads


@dataclass(frozen=True)
class ScriptConfig:
    """Timed key/axis/button events from a JSON file, replayed against the keyboard
    and gamepad mappings on the session's nominal clock (steps / control rate), so a
    human-style run reproduces headless, step for step. See docs/teleop.md."""

    path: str = ""                   # JSON file of events, or
    events: tuple = ()               # the same events inline (dicts), when path is empty
    type: str = "script"
    keyboard: KeyboardConfig = field(default_factory=KeyboardConfig)
    gamepad: GamepadConfig = field(default_factory=GamepadConfig)
    control_hz: float = 20.0


@dataclass(frozen=True)
class DemonstratorDeviceConfig:
    """The demonstrator (the scripted centerline driver) as an input device."""

    type: str = "demonstrator"
    demonstrator: DemonstratorConfig = field(default_factory=DemonstratorConfig)


DeviceConfig = KeyboardConfig | GamepadConfig | ScriptConfig | DemonstratorDeviceConfig
