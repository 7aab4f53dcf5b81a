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
import os
import queue as queue_mod
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from teleop.control_loop import ControlLoop
from teleop.devices.config import DemonstratorDeviceConfig
from teleop.devices.demonstrator import DemonstratorDevice
from teleop.errors import SessionError
from teleop.instructions import BASE_FORWARD_FRAMES
from teleop.sessions.repair import repair_folder
from teleop.sessions.schema import episode_name
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter
from teleop.sessions.splits import split_names
from teleop.supervision import MONITOR, SPEECH
from twin.config import RenderMode
from twin.demonstrator import DemonstratorConfig
from twin.phantoms.custom import LumenFiles
from twin.tasks import Mode, TaskMonitor

FORWARD, TRIGGERED = "forward", "triggered_retraction"


@dataclass(frozen=True)
class RecordConfig:
    phantom: str = "colon"
    phantom_seed: int = 0
    episodes: int = 4
    seed: int = 0                           # draws every episode's plan and twin seed
    retract_fraction: float = 0.5           # share of triggered-retraction episodes
    trigger_window: tuple[float, float] = (0.15, 0.85)   # trigger this far of the way to the target
    max_steps: int = 1500                   # per episode (75 s)
    workers: int = 2
    recorder: RecorderConfig = RecorderConfig()
    demonstrator: DemonstratorConfig = DemonstratorConfig()   # its steering: lumen (default) or centerline
    lumen: LumenFiles | None = None         # a user's mesh + centerline instead of the procedural `phantom`
    render_mode: RenderMode = RenderMode()  # pipelined frames, the rasteriser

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


def run_episode(loop: ControlLoop, plan: EpisodePlan, max_steps: int, on_step=None) -> dict:
    """Drive one planned episode through the loop; returns its outcome."""
    twin = loop.twin
    obs = loop.start_episode(plan.seed, kind=plan.kind, instruction=plan.instruction)
    monitor = TaskMonitor(twin.phantom, cfg=twin.cfg.task)
    start_mm = monitor.update(obs.tip_pos_m, 0.0, Mode.ADVANCE).path_s_mm
    trigger_mm = monitor.trigger_path_mm(start_mm, plan.trigger_fraction)
    triggered_at, outcome, at_limit = None, "timeout", 0
    bend_limit = 0.99 * np.asarray(twin.cfg.scope.max_step_units[1:])
    for _ in range(max_steps):
        obs = loop.step().obs
        at_limit += int(np.any(np.abs(obs.action[1:]) >= bend_limit))
        status = monitor.update(obs.tip_pos_m, obs.action[0], loop.mode)
        if on_step is not None:
            on_step()
        if loop.mode == Mode.ADVANCE:
            if plan.kind == TRIGGERED and status.path_s_mm >= trigger_mm:
                data = ({"origin": "recording plan", "alarm": "simulated physiology alarm"} if plan.trigger == MONITOR
                        else {"origin": "recording plan", "utterance": "stop, pull back"})
                loop.trigger(plan.trigger, {**data, "path_mm": round(status.path_s_mm, 1)})
                triggered_at = obs.step
            elif status.at_target:
                outcome = "reached target" if plan.kind == FORWARD else "reached target before the trigger"
                break
        elif status.at_start:
            outcome = "back at start"
            break
    success = outcome in ("reached target", "back at start")
    loop.end_episode(success=success, outcome=outcome)
    return {"number": plan.number, "seed": plan.seed, "kind": plan.kind, "instruction": plan.instruction,
            "target": twin.target, "steps": loop.obs.step, "triggered_at_step": triggered_at,
            "success": success, "outcome": outcome, "episode_index": loop.episode_index,
            "bend_limit_fraction": at_limit / max(loop.obs.step, 1)}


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
                    res = run_episode(loop, plan, cfg.max_steps, on_step=lambda: progress.put(("step", 1)))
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
            with ctx.Manager() as manager, ctx.Pool(len(paths)) as pool:
                queue = manager.Queue()
                jobs = [pool.apply_async(_worker, (cfg, share, str(p), queue)) for share, p in zip(shares, paths)]
                while not all(j.ready() for j in jobs):     # a worker that fails ends the wait
                    try:
                        report.put(queue.get(timeout=0.5))
                    except queue_mod.Empty:
                        pass
                while not queue.empty():
                    report.put(queue.get())
                results = [r for j in jobs for r in j.get()]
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


def default_workers() -> int:
    return max(1, min(2, os.cpu_count() or 1))

