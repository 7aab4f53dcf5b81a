"""One demonstrator episode: advance to the target, then retract to the start. Shared by the
CLI, the benchmark and the tests; the caller may watch every step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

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
    bend_limit_fraction: float        # steps whose bend command sits at the motors' per-step limit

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
    """`options` go to `Twin.reset`; with a `target` (e.g. {"target": 3}) the episode
    goes to that target, without one to the phantom's task (any target)."""
    obs = twin.reset(seed=seed, options=options)
    target = (options or {}).get("target")
    demonstrator = Demonstrator.for_twin(twin, demonstrator_cfg, target)
    monitor = TaskMonitor(twin.phantom, target, twin.cfg.task)
    mode, fwd, back, max_force, at_limit = Mode.ADVANCE, 0, 0, 0.0, 0
    reached = returned = False
    bend_limit = 0.99 * np.asarray(twin.cfg.scope.max_step_units[1:])
    for _ in range(max_steps):
        action = demonstrator.act(obs, mode)
        at_limit += int(np.any(np.abs(action[1:]) >= bend_limit))
        obs = twin.step(action, render=render)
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
                         twin.clip_count, twin.target, (fwd + back) / twin.cfg.physics.control_hz,
                         at_limit / max(fwd + back, 1))
