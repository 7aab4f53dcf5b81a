"""The scripted centerline expert (twin.expert) as an input device: the demonstrator
of headless recording. It follows the control loop's mode, starting over when the
mode changes (a trigger mid-advance turns it round)."""

from __future__ import annotations

from teleop.devices.base import ControlContext, Device, DeviceOutput, register_device
from teleop.devices.config import ExpertDeviceConfig
from teleop.sessions.events import Source
from twin.demonstrator import Expert


@register_device("expert")
class ExpertDevice(Device):
    source = Source.EXPERT

    def __init__(self, config: ExpertDeviceConfig):
        super().__init__(config)
        self.expert: Expert | None = None
        self._mode = None

    def start_episode(self, twin) -> None:
        self.expert = Expert(twin.paths[twin.target], twin.cfg.scope, twin.start_s, self.config.expert)
        self._mode = None

    def get_action(self, ctx: ControlContext) -> DeviceOutput:
        if self.expert is None:
            self.start_episode(ctx.twin)
        if self._mode is not None and ctx.mode != self._mode:
            self.expert.reset()
        self._mode = ctx.mode
        return DeviceOutput(self.expert.act(ctx.obs, ctx.mode))
