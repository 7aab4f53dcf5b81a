"""One demonstrator episode: advance to the target, then retract to the start. Shared by the
CLI, the benchmark and the tests; the caller may watch every step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable


from twin.demonstrator import Demonstrator, DemonstratorConfig
from twin.sim import Observation, Twin
from twin.tasks import Mode, TaskMonitor, TaskStatus

StepHook = Callable[[Observation, Mode, TaskStatus], None]


@dataclass(frozen=True)
class EpisodeResult:
    reached_target: bool
    returned_to_start: bool
    steps_forward: int
    steps_back: int
    wrong_direction_steps: int
    max_contact_force_n: float
    clipped_actions: int
    target: int
    duration_s: float

    @property
    def success(self) -> bool:
        return self.reached_target and self.returned_to_start

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["success"] = self.success
        return d


def run_demonstrator_episode(twin: Twin, seed: int, max_steps: int = 1500, retract: bool = True,
                             on_step: StepHook | None = None, render: bool = False,
                             demonstrator_cfg: DemonstratorConfig | None = None,
                             options: dict | None = None) -> EpisodeResult:
    """`options` go to `Twin.reset` (e.g. {"target": 3})."""
    obs = twin.reset(seed=seed, options=options)
    demonstrator = Demonstrator(twin.paths[twin.target], twin.cfg.scope, twin.start_s, demonstrator_cfg)
    monitor = TaskMonitor(twin.phantom, twin.target, twin.cfg.task)
    mode, fwd, back, max_force = Mode.ADVANCE, 0, 0, 0.0
    reached = returned = False
    for _ in range(max_steps):
        obs = twin.step(demonstrator.act(obs, mode), render=render)
        status = monitor.update(obs.tip_pos_m, obs.action[0], mode)
        max_force = max(max_force, obs.contact_force_n)
        if on_step is not None:
            on_step(obs, mode, status)
        if mode == Mode.ADVANCE:
            fwd += 1
            if status.at_target:
                reached = True
                if not retract:
                    break
                mode = Mode.RETRACT
                demonstrator.reset()
        else:
            back += 1
            if status.at_start:
                returned = True
                break
    return EpisodeResult(reached, returned, fwd, back, monitor.wrong_direction_steps, float(max_force),
                         twin.clip_count, twin.target, (fwd + back) / twin.cfg.physics.control_hz)
