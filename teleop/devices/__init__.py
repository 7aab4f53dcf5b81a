"""Input devices: keyboard, gamepad, scripted input file and the demonstrator, each
mapping to `[a_fwd, a_ud, a_lr]` in motor units. `make_device(config)` builds one from
its config (teleop.devices.config), keyed by the config's `type`."""

from teleop.devices import demonstrator, gamepad, keyboard, script  # noqa: F401  (register the devices)
from teleop.devices.base import DEVICES, ControlContext, Device, DeviceOutput, make_device

__all__ = ["DEVICES", "ControlContext", "Device", "DeviceOutput", "make_device"]
