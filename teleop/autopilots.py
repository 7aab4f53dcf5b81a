"""What the teleop window's hand-off key (P) can give control to: a name -> a factory of
(options) -> (control source, its trigger supervisor, or None for direct triggers). The
teleop layer knows the demonstrator; the policy layer adds "policy" (the EndoLIFT
runtime with its trigger supervisor, `endolift.cli`), so teleop never imports endolift."""

from __future__ import annotations

from typing import Callable

Factory = Callable[[dict], tuple]


def _demonstrator(options: dict) -> tuple:
    from teleop.devices import make_device
    from teleop.devices.config import DemonstratorDeviceConfig

    return make_device(DemonstratorDeviceConfig()), None


AUTOPILOTS: dict[str, Factory] = {"demonstrator": _demonstrator}
