"""The demonstrator (`twin.demonstrator`, the scripted driver) as an input device, for
headless recording and as an autopilot. It follows the control loop's mode, starting
over when the mode changes (a trigger mid-advance turns it round); each back-off it
begins goes to the session's event log with its reason."""

from __future__ import annotations

from teleop.devices.base import ControlContext, Device, DeviceOutput, register_device
from teleop.devices.config import DemonstratorDeviceConfig
from teleop.sessions.events import LogKind, Source
from twin.demonstrator import Demonstrator


@register_device("demonstrator")
class DemonstratorDevice(Device):
    source = Source.DEMONSTRATOR

    def __init__(self, config: DemonstratorDeviceConfig):
        super().__init__(config)
        self.demonstrator: Demonstrator | None = None
        self._mode = None

    def start_episode(self, twin) -> None:
        self.demonstrator = Demonstrator.for_twin(twin, self.config.demonstrator)
        self._mode = None

    def get_action(self, ctx: ControlContext) -> DeviceOutput:
        if self.demonstrator is None:
            self.start_episode(ctx.twin)
        if self._mode is not None and ctx.mode != self._mode:
            self.demonstrator.reset()
        self._mode = ctx.mode
        action = self.demonstrator.act(ctx.obs, ctx.mode)
        log = [(LogKind.BACKOFF, {"reason": r, "mode": ctx.mode.value}) for r in self.demonstrator.pop_backoffs()]
        return DeviceOutput(action, log=log)
