"""Headless demonstration recording by the demonstrator (the scripted driver), on both cores.

Episodes follow the paper's data: forward navigation to the target, and triggered
retraction, where an urgent event at a random point of the advance switches the
instruction to `urgent retraction` and the demonstrator pulls back to the start: the frames
just before and after the trigger are nearly the same view with opposite axial
actions (intent aliasing). Forward instructions are drawn from the paper's base table
with its frame counts as weights. Each worker process writes its own session file."""

from __future__ import annotations

import json
import multiprocessing as mp
import queue as queue_mod
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from teleop.control_loop import ControlLoop
from teleop.devices.config import DemonstratorDeviceConfig
from teleop.devices.demonstrator import DemonstratorDevice
from teleop.episode import run_loop_episode
from teleop.errors import SessionError
from teleop.instructions import BASE_FORWARD_FRAMES
from teleop.pacing import default_workers
from teleop.sessions.repair import repair_folder
from teleop.sessions.schema import episode_name
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter
from teleop.sessions.splits import split_names
from teleop.supervision import MONITOR, SPEECH
from twin.config import RECORD_RENDER, RenderMode
from twin.config import DemonstratorConfig
from twin.phantoms.custom import LumenFiles
from twin.episode import bend_at_limit
from twin.protocol import DEMONSTRATION_LIMITS, EpisodeLimits, Task
from twin.flags import option
from twin.processes import silence_stdout

FORWARD, TRIGGERED = "forward", "triggered_retraction"


@dataclass(frozen=True)
class RecordConfig:
    phantom: str = "colon"
    phantom_seed: int = 0
    episodes: int = option(4, "episodes to record")
    seed: int = option(0, "draws every episode's plan and twin seed")
    retract_fraction: float = option(0.5, "share of episodes where an urgent trigger switches to retraction")
    trigger_window: tuple[float, float] = (0.15, 0.85)   # trigger this far of the way to the target
    max_steps: int = option(1500, "control steps per episode (1500: 75 s)")
    workers: int = option(default_workers(), "processes, one session file each (one per core, at most 2)")
    recorder: RecorderConfig = RecorderConfig()
    demonstrator: DemonstratorConfig = DemonstratorConfig()   # its steering: lumen (default) or centerline
    lumen: LumenFiles | None = None         # a user's mesh + centerline instead of the procedural `phantom`
    render_mode: RenderMode = RECORD_RENDER  # pipelined frames, the rasteriser (gl by default)

    def limits(self, hz: float) -> EpisodeLimits:
        return replace(DEMONSTRATION_LIMITS, episode_max_s=self.max_steps / hz)

    @property
    def name(self) -> str:
        """What the session files are called after: the phantom, or the user's mesh file."""
        return Path(self.lumen.mesh).stem if self.lumen else self.phantom

    def make_twin(self):
        from twin.calibration import default_config
        from twin.sim import Twin

        return Twin(self.lumen.load() if self.lumen else self.phantom,
                    self.render_mode.applied(default_config()), render=self.recorder.frames,
                    phantom_seed=self.phantom_seed)

    def __post_init__(self):
        if self.episodes < 1:
            raise SessionError(f"--episodes must be at least 1, got {self.episodes}")
        if not 0.0 <= self.retract_fraction <= 1.0:
            raise SessionError(f"--retract-fraction must be in [0, 1], got {self.retract_fraction}")
        if self.workers < 1:
            raise SessionError(f"--workers must be at least 1, got {self.workers}")


@dataclass(frozen=True)
class EpisodePlan:
    number: int                 # in the whole run
    seed: int                   # Twin.reset seed
    kind: str                   # FORWARD or TRIGGERED
    instruction: str            # forward form used before any trigger
    trigger_fraction: float     # of the way from start to target (TRIGGERED only)
    trigger: str                # MONITOR or SPEECH


def plan_episodes(cfg: RecordConfig) -> list[EpisodePlan]:
    rng = np.random.default_rng(cfg.seed)
    forms = list(BASE_FORWARD_FRAMES)
    weights = np.array(list(BASE_FORWARD_FRAMES.values()), dtype=float)
    n_trig = int(round(cfg.retract_fraction * cfg.episodes))
    kinds = np.array([TRIGGERED] * n_trig + [FORWARD] * (cfg.episodes - n_trig))
    rng.shuffle(kinds)
    plans = []
    for k, kind in enumerate(kinds):
        plans.append(EpisodePlan(k, int(rng.integers(2**31)), str(kind),
                                 str(rng.choice(forms, p=weights / weights.sum())),
                                 float(rng.uniform(*cfg.trigger_window)), str(rng.choice([MONITOR, SPEECH]))))
    return plans


TRIGGER_DATA = {MONITOR: {"origin": "recording plan", "alarm": "simulated physiology alarm"},
                SPEECH: {"origin": "recording plan", "utterance": "stop, pull back"}}


def run_episode(loop: ControlLoop, plan: EpisodePlan, limits: EpisodeLimits = DEMONSTRATION_LIMITS,
                on_step=None) -> dict:
    """Drive one planned episode through the loop (the episode protocol, `twin.protocol`);
    returns its outcome."""
    twin = loop.twin
    at_limit = 0

    def watch(obs, verdict):
        nonlocal at_limit
        at_limit += bend_at_limit(obs.action, twin.cfg.scope.max_step_units)
        if on_step is not None:
            on_step()

    res = run_loop_episode(loop, plan.seed, Task.RETRACTION if plan.kind == TRIGGERED else Task.NAVIGATION,
                           limits, trigger=plan.trigger, trigger_data=TRIGGER_DATA[plan.trigger],
                           trigger_fraction=plan.trigger_fraction, kind=plan.kind, instruction=plan.instruction,
                           on_step=watch)
    return {"number": plan.number, "seed": plan.seed, "kind": plan.kind, "instruction": plan.instruction,
            "target": twin.target, "steps": res.steps, "triggered_at_step": res.triggered_at_step,
            "success": res.success, "outcome": res.outcome.value, "episode_index": loop.episode_index,
            "bend_limit_fraction": at_limit / max(res.steps, 1)}


def _worker(cfg: RecordConfig, plans: list[EpisodePlan], path: str, progress) -> list[dict]:
    """Record `plans` into one session file; `progress.put((kind, value))` after each step
    and episode (a queue across processes, or the caller's bar in-process)."""
    results = []
    with cfg.make_twin() as twin:
        writer = SessionWriter.create(path, SessionMeta.from_twin(twin, cfg.phantom_seed), cfg.recorder)
        try:
            with DemonstratorDevice(DemonstratorDeviceConfig(demonstrator=cfg.demonstrator)) as device:
                loop = ControlLoop(twin, device, writer=writer, render=cfg.recorder.frames)
                for plan in plans:
                    res = run_episode(loop, plan, cfg.limits(twin.cfg.physics.control_hz),
                                      on_step=lambda: progress.put(("step", 1)))
                    results.append({**res, "file": Path(path).name})
                    progress.put(("episode", res["success"]))
        finally:
            writer.finalize()
    return results


class _Progress:
    """The bar, fed like the queue the worker processes use."""

    def __init__(self, bar):
        self.bar, self.steps, self.ok = bar, 0, 0

    def put(self, item) -> None:
        kind, value = item
        if kind == "step":
            self.steps += value
            if self.steps % 20 == 0:
                self.bar.set_postfix(steps=self.steps, ok=self.ok, refresh=False)
        else:
            self.ok += int(value)
            self.bar.update(1)
            self.bar.set_postfix(steps=self.steps, ok=self.ok)


def part_paths(out_dir: Path, cfg: RecordConfig) -> list[Path]:
    n = min(cfg.workers, cfg.episodes)
    return [out_dir / f"{cfg.name}_seed{cfg.seed}_part{k}.h5" for k in range(n)]


def record(cfg: RecordConfig, out_dir: str | Path, progress: bool = True, ray_address: str | None = None) -> dict:
    """Record `cfg.episodes` episodes into `out_dir`; returns (and writes) a summary.
    `ray_address`: each part file is a Ray task on that cluster (`teleop.ray_tasks`)
    instead of a local worker process; the same files and summary."""
    from twin.phantoms import build_phantom

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    repaired = repair_folder(out_dir)        # files an earlier, killed run left open for write
    paths = part_paths(out_dir, cfg)
    for p in paths:
        if p.exists():
            raise SessionError(f"{p} exists; refusing to overwrite a recording (use another --out or --seed)")
    # fill the mesh cache once, not per worker (a user's lumen is checked here, before any file is made)
    if cfg.lumen:
        cfg.lumen.load()
    else:
        build_phantom(cfg.phantom, cfg.phantom_seed)
    plans = plan_episodes(cfg)
    shares = [plans[k::len(paths)] for k in range(len(paths))]
    bar = tqdm(total=cfg.episodes, desc=f"recording {cfg.name}", unit="episode", disable=not progress)
    report = _Progress(bar)
    try:
        if ray_address is not None:
            from teleop.ray_tasks import run_tasks

            parts = run_tasks(_worker, [(cfg, share, str(p)) for share, p in zip(shares, paths)], ray_address,
                              progress=report)
            results = [r for part in parts for r in part]
        elif len(paths) == 1:
            results = _worker(cfg, shares[0], str(paths[0]), report)
        else:
            ctx = mp.get_context("spawn")       # no fork after open3d's threads
            # not mp.Pool: its daemonic workers cannot start a twin's render process (the gl
            # renderer, --pipelined, a moving wall)
            with ctx.Manager() as manager, ProcessPoolExecutor(len(paths), mp_context=ctx,
                                                               initializer=silence_stdout) as ex:
                queue = manager.Queue()
                jobs = [ex.submit(_worker, cfg, share, str(p), queue) for share, p in zip(shares, paths)]
                while not all(j.done() for j in jobs):      # a worker that fails ends the wait
                    try:
                        report.put(queue.get(timeout=0.5))
                    except queue_mod.Empty:
                        pass
                while not queue.empty():
                    report.put(queue.get())
                results = [r for j in jobs for r in j.result()]
    finally:
        bar.close()
    total_steps = sum(r["steps"] for r in results)
    keys = [f"{r['file'][:-3]}/{episode_name(r['episode_index'])}" for r in results]
    summary = {"phantom": cfg.name, "config": asdict(cfg), "files": [p.name for p in paths],
               "episodes": sorted(results, key=lambda r: r["number"]), "steps": total_steps,
               "success_rate": sum(r["success"] for r in results) / len(results),
               # steps whose bend command sits at the motors' per-step limit (bang-bang bending)
               "bend_limit_fraction": sum(r["bend_limit_fraction"] * r["steps"] for r in results) / max(total_steps, 1),
               "split": split_names(keys), "repaired": [p.name for p in repaired]}
    if cfg.recorder.frames:     # a picture of what was recorded, read back from the file
        from teleop.sessions.contact_sheet import session_sheet

        summary["sheet"] = str(session_sheet(paths[0], out_dir / f"{cfg.name}_seed{cfg.seed}_sheet.png"))
    (out_dir / f"{cfg.name}_seed{cfg.seed}_summary.json").write_text(json.dumps(summary, indent=2))
    return summary

