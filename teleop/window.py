"""The teleop window (pygame): the tip camera, an outside view of the scope in the
phantom, and a status panel (instruction and mode, control source, M1-M4, recording
state, the last events). Drawing only: it reads the loop's state, it changes nothing."""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from twin.outside_view import OutsideView

PANEL_W = 340
BG, FG, DIM = (18, 20, 26), (230, 230, 230), (140, 146, 160)
RED, GREEN, AMBER = (235, 70, 60), (90, 210, 110), (250, 180, 60)


@dataclass
class PanelState:
    """What the panel shows besides the loop itself."""

    phantom: str
    rate_hz: float
    recorded_steps: int
    record_path: str | None
    speed_level: str
    keys_help: str


class TeleopWindow:
    def __init__(self, twin, title: str = "EndoLIFT Twin teleop"):
        import pygame

        self.pg = pygame
        # The window only blits pixels, but SDL presents them on X11 through an OpenGL
        # (GLX) renderer by default. libglvnd lets a thread have a GLX or an EGL context
        # current, not both, and the tip camera's EGL renderer lives on this thread: the
        # first present then dies with BadAccess (X_GLXMakeCurrent). SDL's software
        # framebuffer (XShm) uses no GL at all.
        os.environ["SDL_FRAMEBUFFER_ACCELERATION"] = "0"
        pygame.display.init()     # no pygame.init(): the mixer would probe for sound cards
        pygame.font.init()
        self.size = twin.cfg.camera.width_px
        self.screen = pygame.display.set_mode((2 * self.size + PANEL_W, self.size))
        pygame.display.set_caption(title)
        self.outside = OutsideView(twin.phantom, self.size)
        self.font = pygame.font.Font(None, 22)
        self.small = pygame.font.Font(None, 18)
        self.twin = twin

    def _text(self, text: str, pos, color=FG, font=None) -> None:
        self.screen.blit((font or self.font).render(text, True, color), pos)

    def draw(self, loop, panel: PanelState) -> None:
        pg, obs = self.pg, loop.obs
        self.screen.fill(BG)
        if obs.rgb is not None:
            self.screen.blit(pg.surfarray.make_surface(np.ascontiguousarray(obs.rgb.swapaxes(0, 1))), (0, 0))
        outside = self.outside.draw(self.twin.link_positions())[..., ::-1]
        self.screen.blit(pg.surfarray.make_surface(np.ascontiguousarray(outside.swapaxes(0, 1))), (self.size, 0))
        x, y = 2 * self.size + 12, 10
        mode_color = RED if loop.mode.value == "retract" else GREEN

        def line(text, color=FG, font=None, gap=22):
            nonlocal y
            self._text(text, (x, y), color, font)
            y += gap

        line(f"{panel.phantom}   t {obs.time_s:6.2f} s   {panel.rate_hz:4.1f} Hz", DIM)
        line(f"instruction: {loop.instruction}", mode_color)
        line(f"mode: {loop.mode.value}", mode_color)
        line(f"control: {loop.source.value}" + ("  (autopilot)" if loop.autopilot_in_control else ""),
             AMBER if loop.autopilot_in_control else FG)
        line(f"speed: {panel.speed_level}", DIM)
        y += 4
        for name, v in zip(("M1", "M2", "M3", "M4"), obs.motors):
            line(f"{name} {v:9.0f}", FG, gap=20)
        line(f"action {' '.join(f'{a:6.1f}' for a in obs.action)}", DIM, gap=20)
        line(f"depth {obs.depth_mm:6.1f} mm  bend {obs.bend_deg[0]:5.1f}/{obs.bend_deg[1]:5.1f} deg", DIM, gap=20)
        line(f"contact {obs.contact_force_n:4.2f} N", DIM)
        if panel.record_path is None:
            line("recording: off (no --record)", DIM)
        elif loop.recording:
            pg.draw.circle(self.screen, RED, (x + 6, y + 7), 6)
            self._text(f"REC  {panel.recorded_steps} steps", (x + 18, y), RED)
            y += 22
        else:
            line(f"recording paused ({panel.recorded_steps} steps)", AMBER)
        y += 4
        line("last events:", DIM, gap=18)
        for text in list(loop.log_tail)[-6:]:
            line(text[:44], FG, self.small, gap=17)
        y = self.size - 16 * len(panel.keys_help.split("\n")) - 6
        for text in panel.keys_help.split("\n"):
            line(text, DIM, self.small, gap=16)
        pg.display.flip()

    def closed(self) -> bool:
        """Drain the window's events (so the desktop sees it respond); True once the
        user closed it. For callers whose input does not come from this window."""
        return any(ev.type == self.pg.QUIT for ev in self.pg.event.get())

    def screenshot(self, path: str) -> None:
        self.pg.image.save(self.screen, path)
