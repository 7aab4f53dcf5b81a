"""Device mappings, driven without a display: pygame events posted under SDL's dummy
driver (keyboard, gamepad), a timed script, and the demonstrator; plus the hand-off and
takeover logic of the control loop."""

import json

import numpy as np
import pygame
import pytest

from teleop.control_loop import ControlLoop
from teleop.devices import DEVICES, make_device
from teleop.devices.base import ControlContext
from teleop.devices.config import DemonstratorDeviceConfig, GamepadConfig, KeyboardConfig, ScriptConfig
from teleop.devices.gamepad import dead_zone
from teleop.errors import DeviceError
from teleop.sessions.events import ControlEvent, Source
from twin.mode import Mode


@pytest.fixture
def display():
    pygame.display.init()
    pygame.display.set_mode((64, 64))
    yield
    pygame.display.quit()


def _pump(device, *events):
    for ev in events:
        pygame.event.post(ev)
    for ev in pygame.event.get():
        device.handle_event(ev)
    return device.get_action(ControlContext(None, Mode.ADVANCE, "normal navigation"))


def _key(kind, key):
    return pygame.event.Event(kind, key=key, mod=0, unicode="", scancode=0)


def test_registry_covers_every_device_and_names_an_unknown_one():
    assert set(DEVICES) == {"keyboard", "gamepad", "script", "demonstrator"}
    assert type(make_device(KeyboardConfig())).__name__ == "KeyboardDevice"

    class Bogus:
        type = "joystick3d"
    with pytest.raises(DeviceError, match="unknown device type 'joystick3d'"):
        make_device(Bogus())


def test_keyboard_mapping_signs_speed_hold_and_triggers(display):
    kb = make_device(KeyboardConfig())
    with kb:
        out = _pump(kb, _key(pygame.KEYDOWN, pygame.K_w))
        assert np.allclose(out.action, [-30.0, 0.0, 0.0]) and out.active      # level 2/4: 50 % of 60, advancing
        out = _pump(kb, _key(pygame.KEYDOWN, pygame.K_UP), _key(pygame.KEYDOWN, pygame.K_RIGHT))
        assert np.allclose(out.action, [-30.0, 75.0, 75.0])                   # up and right are positive
        out = _pump(kb, _key(pygame.KEYDOWN, pygame.K_e))                      # speed up: 75 %
        assert np.allclose(out.action, [-45.0, 112.5, 112.5])
        out = _pump(kb, _key(pygame.KEYDOWN, pygame.K_SPACE))                  # hold wins
        assert np.allclose(out.action, 0.0)
        out = _pump(kb, _key(pygame.KEYUP, pygame.K_SPACE), _key(pygame.KEYUP, pygame.K_w),
                    _key(pygame.KEYUP, pygame.K_UP), _key(pygame.KEYUP, pygame.K_RIGHT),
                    _key(pygame.KEYDOWN, pygame.K_s))
        assert np.allclose(out.action, [45.0, 0.0, 0.0])                       # retract: a_fwd > 0
        out = _pump(kb, _key(pygame.KEYDOWN, pygame.K_m), _key(pygame.KEYDOWN, pygame.K_v),
                    _key(pygame.KEYDOWN, pygame.K_p), _key(pygame.KEYDOWN, pygame.K_t))
        assert out.events == [ControlEvent.MONITOR_ALARM, ControlEvent.SPEECH, ControlEvent.HANDOFF,
                              ControlEvent.TAKEOVER]
        assert _pump(kb).events == []                                           # each event once


def test_keyboard_mapping_is_configurable(display):
    kb = make_device(KeyboardConfig(advance="i", speed_levels=(1.0,), initial_level=0))
    with kb:
        assert np.allclose(_pump(kb, _key(pygame.KEYDOWN, pygame.K_i)).action, [-60.0, 0, 0])
        assert np.allclose(_pump(kb, _key(pygame.KEYDOWN, pygame.K_w)).action, [-60.0, 0, 0])


class _FakeJoystick:
    def __init__(self, index):
        self.index = index

    def get_name(self):
        return "test pad"

    def get_instance_id(self):
        return 0


def test_gamepad_axes_dead_zone_buttons(display, monkeypatch):
    monkeypatch.setattr(pygame.joystick, "get_count", lambda: 1)
    monkeypatch.setattr(pygame.joystick, "Joystick", _FakeJoystick)
    pad = make_device(GamepadConfig())
    with pad:
        def axis(i, v):
            return pygame.event.Event(pygame.JOYAXISMOTION, instance_id=0, joy=0, axis=i, value=v)

        out = _pump(pad, axis(1, -1.0))                       # left stick up: advance at 50 %
        assert np.allclose(out.action, [-30.0, 0, 0]) and out.active
        out = _pump(pad, axis(1, 0.0), axis(4, -1.0), axis(3, 1.0))   # right stick up-right
        assert np.allclose(out.action, [0, 75.0, 75.0])
        out = _pump(pad, axis(4, 0.1), axis(3, 0.0))          # inside the dead zone
        assert np.allclose(out.action, 0.0) and not out.active
        out = _pump(pad, pygame.event.Event(pygame.JOYBUTTONDOWN, instance_id=0, joy=0, button=5),
                    axis(1, 0.56))                            # RB: 75 %; (0.56 - 0.12) / 0.88 = 0.5
        assert np.allclose(out.action, [0.5 * 0.75 * 60, 0, 0])
        out = _pump(pad, pygame.event.Event(pygame.JOYBUTTONDOWN, instance_id=0, joy=0, button=2),
                    pygame.event.Event(pygame.JOYBUTTONDOWN, instance_id=0, joy=0, button=7))
        assert out.events == [ControlEvent.MONITOR_ALARM, ControlEvent.HANDOFF]
        out = _pump(pad, pygame.event.Event(pygame.JOYBUTTONDOWN, instance_id=0, joy=0, button=0))
        assert np.allclose(out.action, 0.0)                   # A holds
        out = _pump(pad, pygame.event.Event(pygame.JOYAXISMOTION, instance_id=3, joy=3, axis=1, value=-1.0))
        assert np.allclose(out.action, 0.0)                   # another pad's stick is ignored
    assert dead_zone(-0.12, 0.12) == 0.0 and dead_zone(1.0, 0.12) == 1.0


def test_missing_gamepad_is_one_clear_error(display, monkeypatch):
    monkeypatch.setattr(pygame.joystick, "get_count", lambda: 0)
    with pytest.raises(DeviceError, match="no gamepad at index 0 \\(pygame sees 0\\)"):
        make_device(GamepadConfig()).connect()


def _script(tmp_path, events):
    p = tmp_path / "script.json"
    p.write_text(json.dumps({"events": events}))
    return str(p)


def test_script_replays_timed_keys_axes_and_buttons(tmp_path):
    path = _script(tmp_path, [{"t": 0.1, "key": "w"}, {"t": 0.2, "axis": 3, "value": -1.0},
                              {"t": 0.3, "key": "w", "down": False}, {"t": 0.3, "button": 3},
                              {"t": 0.35, "key": "m"}])
    dev = make_device(ScriptConfig(path=path))
    ctx = ControlContext(None, Mode.ADVANCE, "normal navigation")
    outs = [dev.get_action(ctx) for _ in range(9)]            # t = 0.00 .. 0.40 s
    a = np.array([o.action for o in outs])
    assert np.allclose(a[:2], 0.0)
    assert np.allclose(a[2], [-30.0, 0, 0]) and np.allclose(a[4], [-30.0, 0, -75.0])
    assert np.allclose(a[6], [0, 0, -75.0])
    assert outs[6].events == [ControlEvent.SPEECH] and outs[7].events == [ControlEvent.MONITOR_ALARM]
    assert dev.finished


@pytest.mark.parametrize("events, msg", [
    ([{"key": "w"}], "event 0: needs a time"),
    ([{"t": 1.0}], "event 0: needs exactly one of key, axis, button"),
    ([{"t": 0, "key": "w"}, {"t": 1, "axis": 1, "value": 3}], "event 1: an axis event needs a value in"),
])
def test_bad_script_names_the_event(tmp_path, events, msg):
    with pytest.raises(DeviceError, match=msg):
        make_device(ScriptConfig(path=_script(tmp_path, events)))
    with pytest.raises(DeviceError, match="does not exist"):
        make_device(ScriptConfig(path=str(tmp_path / "none.json")))


def test_handoff_to_the_autopilot_and_takeover_by_input(colon_twin, tmp_path):
    """P hands control to the autopilot (the demonstrator standing in for the policy); the
    operator pressing W takes it back, which marks that step as a takeover."""
    path = _script(tmp_path, [{"t": 0.25, "key": "p"}, {"t": 1.0, "key": "w"}, {"t": 1.2, "key": "m"}])
    op = make_device(ScriptConfig(path=path))
    loop = ControlLoop(colon_twin, op, autopilot=make_device(DemonstratorDeviceConfig()), render=False)
    loop.start_episode(seed=2)
    infos = [loop.step() for _ in range(30)]
    sources = [i.source for i in infos]
    assert sources[:5] == [Source.TELEOP] * 5 and set(sources[5:20]) == {Source.DEMONSTRATOR}
    assert sources[20] == Source.TELEOP and infos[20].human_takeover
    assert sum(i.human_takeover for i in infos) == 1
    assert all(i.obs.action[0] < 0 for i in infos[6:20])    # the demonstrator advanced while in control
    assert loop.instruction == "urgent retraction" and loop.mode == Mode.RETRACT
    assert any("hand-off to expert" in t for t in loop.log_tail) and any("takeover" in t for t in loop.log_tail)


def test_handoff_without_an_autopilot_is_noted_not_obeyed(colon_twin, tmp_path):
    path = _script(tmp_path, [{"t": 0.0, "key": "p"}])
    loop = ControlLoop(colon_twin, make_device(ScriptConfig(path=path)), render=False)
    loop.start_episode(seed=2)
    info = loop.step()
    assert info.source == Source.TELEOP and any("no policy" in t for t in loop.log_tail)
