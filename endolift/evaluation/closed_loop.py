"""`endolift-twin eval closed-loop`: the paper's closed-loop phantom pilot in the twin.

Per phantom, `trials` navigation trials (forward navigation from the start region into
any of the phantom's target regions: the colon's and stomach's one, any of the lung's
eight branch endpoints, as in the paper's protocol) and `trials` triggered-retraction trials (forward navigation until a
monitor or speech trigger at a random point of the way, then urgent retraction back to
the start region), each from a seeded start (depth +-3 mm, bend +-10 deg). The
policy drives through the same runtime and supervisor as the hand-off demo, with
lockstep inference (plans arrive a fixed number of control steps after their frame), so
every trial is reproducible. Trials run in worker processes, one per core; each writes
its session (no frames) for replay and for the transition graph.

The twin renders only the frames the policy plans from (one per replan), at
`render_px` (128 by default: the policy's 64 px frame area-resized from it differs from
the one resized from 480 px by about half a grey level on average); `render_px=None`
renders at 480. Each trial also reports its bending activity, contact forces and bend.

A policy is any `endolift.policies.load_policy` spec (a folder, module:Class). Each
ablation set of `ablate` (`RuntimeConfig.ablate`: frames, route, proprio) is an arm of
its own beside each policy, on the same starts: its row is labelled "policy [frames]"."""

from __future__ import annotations

import multiprocessing as mp
import re
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm import tqdm

from endolift.runtime.episode import run_protocol_episode
from twin.processes import silence_stdout
from endolift.runtime.policy_runtime import LOCKSTEP, PolicyRuntime, RuntimeConfig
from endolift.runtime.worker_cache import WORKER
from endolift.stats import clopper_pearson, fisher_exact
from endolift.supervisor.trigger_supervisor import SupervisorConfig, TriggerSupervisor
from teleop.control_loop import ControlLoop
from teleop.errors import SessionError
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter
from teleop.supervision import MONITOR, SPEECH
from twin.protocol import TRIAL_LIMITS, EpisodeLimits, Task
from twin.flags import option


@dataclass(frozen=True)
class ClosedLoopConfig:
    phantoms: tuple[str, ...] = ("colon", "lung", "stomach")
    trials: int = option(10, "per phantom and mode")
    seed: int = option(0, "draws every trial's start and trigger")
    trigger_window: tuple[float, float] = (0.3, 0.7)   # trigger this far of the way to the target
    limits: EpisodeLimits = TRIAL_LIMITS   # time limits of navigation, trigger and retraction
    workers: int = option(2, "trial processes, one per core")
    runtime: RuntimeConfig = field(default_factory=lambda: RuntimeConfig(inference=LOCKSTEP, lockstep_delay_steps=3))
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    render_px: int | None = option(128, "tip-camera render size for the policy's frames (480: the full frame)")
    motion: str = option("none", "physiological motion of the wall in every trial (drawn by the gl renderer; "
                                 "docs/twin.md#walls)", choices=["none", "breathing", "peristalsis", "all"])
    yielding_wall: bool = option(False, "the drawn wall yields where the scope presses it (docs/twin.md#walls)")
    # the policy's frames are drawn when it plans (`Twin.render_frame`, of the current pose),
    # so pipelining, which overlaps a step's frame with the next step's physics, has no part here
    # gl by default, as `record` and `dagger` draw: the same frames as PyBullet's to a few
    # hundredths of a grey level for two thirds of the trial's time (docs/handoff.md)
    renderer: str = option("gl", "the tip camera's rasteriser: gl, or PyBullet's (the README's still-wall "
                                 "tables; a moving or yielding wall takes gl)", choices=["gl", "pybullet"])
    # each entry an arm per policy: () the intact inputs, ("frames",) grey frames, ...
    ablate: tuple[tuple[str, ...], ...] = ((),)

    def __post_init__(self):
        RuntimeConfig(ablate=tuple(a for arm in self.ablate for a in arm))     # names checked here
        if self.trials < 1:
            raise SessionError(f"--trials must be at least 1, got {self.trials}")
        if self.workers < 1:
            raise SessionError(f"--workers must be at least 1, got {self.workers}")


@dataclass(frozen=True)
class Trial:
    policy: str            # the arm's label: the policy's, with its ablation ("shipped [frames]")
    checkpoint: str        # the policy's spec (`load_policy`)
    phantom: str
    mode: Task
    number: int
    seed: int
    trigger: str           # MONITOR or SPEECH (retraction trials)
    trigger_fraction: float
    ablate: tuple[str, ...] = ()


def arm_label(label: str, ablate: tuple[str, ...]) -> str:
    return f"{label} [{'+'.join(ablate)}]" if ablate else label


def file_name(label: str) -> str:
    """An arm's label as a folder or file name: "DINOv2 + MLP [frames+route]" -> "DINOv2_MLP_frames_route"."""
    return re.sub(r"[^A-Za-z0-9.-]+", "_", label).strip("_")


def plan_trials(cfg: ClosedLoopConfig, policies: dict[str, str]) -> list[Trial]:
    """The same starts for every policy and ablation (paired comparison)."""
    rng = np.random.default_rng(cfg.seed)
    base = []
    for ph in cfg.phantoms:
        for mode in (Task.NAVIGATION, Task.RETRACTION):
            for k in range(cfg.trials):
                base.append((ph, mode, k, int(rng.integers(2**31)), str(rng.choice([MONITOR, SPEECH])),
                             float(rng.uniform(*cfg.trigger_window))))
    return [Trial(arm_label(label, ablate), spec, *b, ablate=tuple(ablate))
            for label, spec in policies.items() for ablate in cfg.ablate for b in base]


def twin_config(render_px: int | None, motion: str = "none", yielding_wall: bool = False, renderer: str = "gl"):
    """The twin of the trials: the nominal one, its camera at `render_px` when given, drawn
    by `renderer`, its wall moving under `motion` (which PyBullet's renderer cannot draw: gl
    draws it) and drawn yielding under the scope with `yielding_wall`."""
    from twin.calibration import default_config
    from twin.config import RenderMode, with_wall

    cfg = with_wall(RenderMode(renderer=renderer).applied(default_config()), motion, yielding_wall)
    if render_px is None:
        return cfg
    return replace(cfg, camera=replace(cfg.camera, width_px=render_px, height_px=render_px))


def motion_stats(trace: np.ndarray) -> dict:
    """Bending activity (the ex-vivo table's definition), contact and bend of a trial,
    under forward navigation and after a switch to urgent retraction."""
    from endolift.runtime.trigger_report import bending_active

    out = {}
    for name, rows in (("nav", trace[trace[:, 5] == 0]), ("ret", trace[trace[:, 5] == 1])):
        if len(rows):
            out[f"bending_active_{name}"] = float(bending_active(rows[:, :3]).mean())
            out[f"contact_n_median_{name}"] = float(np.median(rows[:, 3]))
            out[f"contact_n_max_{name}"] = float(rows[:, 3].max())
            out[f"bend_deg_max_{name}"] = float(rows[:, 4].max())
    return out


def _run_trial(args) -> dict:
    trial, cfg, out_dir = args
    import torch

    from twin.sim import Twin

    t0 = time.perf_counter()
    torch.set_num_threads(1)
    policy = WORKER.policy(trial.checkpoint)
    look = (cfg.render_px, cfg.motion, cfg.yielding_wall, cfg.renderer)
    twin = WORKER.twin((trial.phantom, *look), lambda: Twin(trial.phantom, twin_config(*look)))
    path = Path(out_dir) / file_name(trial.policy) / f"{trial.phantom}_{trial.mode}_{trial.number:02d}.h5"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.unlink(missing_ok=True)
    writer = SessionWriter.create(path, SessionMeta.from_twin(twin, 0), RecorderConfig(frames=False))
    runtime = PolicyRuntime(policy, replace(cfg.runtime, seed=trial.seed % 100000, ablate=trial.ablate))
    supervisor = TriggerSupervisor(cfg.supervisor, seed=trial.seed)
    try:
        with runtime:
            loop = ControlLoop(twin, runtime, writer=writer, supervisor=supervisor, render=False)
            res = run_protocol_episode(loop, trial.seed, trial.mode, trial.trigger, trial.trigger_fraction,
                                       cfg.limits)
    finally:
        writer.finalize()
    inf = runtime.stats["inference_s"]
    tip = twin.rest_position(twin.tip_pose()[0])
    # which target region the tip ended in: the lung's navigation succeeds in any of its
    # eight, and `target` is the one the trial drew (a route-cue policy's planned one)
    reached = next((k for k, region in enumerate(twin.phantom.targets) if region.contains(tip)), None)
    return {**asdict(trial), "success": res.success, "outcome": res.outcome.value, "steps": res.steps,
            **motion_stats(res.trace), "wall_s": round(time.perf_counter() - t0, 2),
            "target": int(twin.target), "reached_region": reached, "triggered_at_step": res.triggered_at_step,
            "switched_at_step": res.switched_at_step, "wrong_direction_steps": res.wrong_direction_steps,
            "interventions": runtime.stats["interventions"],
            "faults": runtime.stats["faults"], "inference_ms_median": 1e3 * float(np.median(inf)) if inf else None,
            "session": str(path)}


def run_closed_loop(cfg: ClosedLoopConfig, policies: dict[str, str], out_dir: str | Path,
                    progress: bool = True, ray_address: str | None = None) -> dict:
    """policies: label -> spec (`load_policy`: a folder, module:Class); two arms in all
    (policies x ablations) are compared by Fisher exact tests.
    `ray_address`: each trial is a Ray task on that cluster (`teleop.ray_tasks`) instead
    of a job of the local pool; the same trials and outcomes."""
    from endolift.policies import load_policy
    from twin.phantoms import build_phantom

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for spec in policies.values():          # a bad policy or ablation fails here, before any worker starts
        policy = load_policy(spec)
        for ablate in cfg.ablate:
            PolicyRuntime(policy, replace(cfg.runtime, ablate=tuple(ablate)))
    for ph in cfg.phantoms:
        build_phantom(ph, 0)                # fill the mesh cache once, not per worker
    trials = plan_trials(cfg, policies)
    jobs = [(t, cfg, str(out)) for t in trials]
    t0 = time.perf_counter()
    bar = tqdm(total=len(jobs), desc="closed-loop trials", unit="trial", disable=not progress)
    results = []
    try:
        if ray_address is not None:
            from teleop.ray_tasks import run_tasks

            def done(res):
                results.append(res)
                bar.update(1)
                bar.set_postfix(ok=sum(r["success"] for r in results), refresh=False)

            run_tasks(_run_trial, [(j,) for j in jobs], ray_address, on_done=done)
        elif cfg.workers == 1:
            for j in jobs:
                results.append(_run_trial(j))
                bar.update(1)
        else:
            # not mp.Pool: its daemonic workers cannot start a twin's render process (the gl
            # renderer, a moving wall)
            ex = ProcessPoolExecutor(cfg.workers, mp_context=mp.get_context("spawn"), initializer=silence_stdout)
            try:
                # in phantom order, so a worker rarely rebuilds its twin
                for fut in as_completed([ex.submit(_run_trial, j) for j in jobs]):
                    results.append(fut.result())
                    bar.update(1)
                    bar.set_postfix(ok=sum(r["success"] for r in results), refresh=False)
            finally:
                ex.shutdown(cancel_futures=True)
    finally:
        bar.close()
        WORKER.clear()
    results.sort(key=lambda r: (r["policy"], r["phantom"], r["mode"], r["number"]))
    labels = list(dict.fromkeys(t.policy for t in trials))
    report = summarize(results, cfg, labels, out)
    report["wall_s"] = round(time.perf_counter() - t0, 1)       # the trials, both workers together
    return report


def _cell_motion(trials: list[dict]) -> dict:
    """Medians over a cell's trials of each trial's motion statistics."""
    keys = sorted({k for r in trials for k in r if k.startswith(("bending_active_", "contact_n_", "bend_deg_"))})
    return {k: float(np.median([r[k] for r in trials if k in r])) for k in keys}


def summarize(results: list[dict], cfg: ClosedLoopConfig, labels: list[str], out: Path) -> dict:
    cells = []
    for label in labels:
        for ph in cfg.phantoms:
            for mode in (Task.NAVIGATION, Task.RETRACTION):
                rs = [r for r in results if r["policy"] == label and r["phantom"] == ph and r["mode"] == mode]
                k = sum(r["success"] for r in rs)
                cells.append({"policy": label, "phantom": ph, "mode": mode, "successes": k, "trials": len(rs),
                              "rate": k / len(rs), "ci95": list(clopper_pearson(k, len(rs))),
                              **_cell_motion(rs)})
    overall = {}
    for label in labels:
        k = sum(c["successes"] for c in cells if c["policy"] == label)
        n = sum(c["trials"] for c in cells if c["policy"] == label)
        overall[label] = {"successes": k, "trials": n, "rate": k / n, "ci95": list(clopper_pearson(k, n))}
    report = {"cells": cells, "overall": overall, "trials": results,
              "config": {"phantoms": list(cfg.phantoms), "trials": cfg.trials, "seed": cfg.seed,
                         "lockstep_delay_steps": cfg.runtime.lockstep_delay_steps,
                         "execute_steps": cfg.runtime.execute_steps, "render_px": cfg.render_px, "motion": cfg.motion,
                         "yielding_wall": cfg.yielding_wall, "renderer": cfg.renderer,
                         "route_error_mm": cfg.runtime.route_error_mm,
                         "ablate": [list(a) for a in cfg.ablate]}}
    if len(labels) == 2:
        a, b = labels
        cmp = []
        for ph in cfg.phantoms:
            for mode in (Task.NAVIGATION, Task.RETRACTION):
                ca, cb = ([c for c in cells if c["policy"] == x and c["phantom"] == ph and c["mode"] == mode][0]
                          for x in (a, b))
                cmp.append({"phantom": ph, "mode": mode, "p": fisher_exact(ca["successes"], ca["trials"],
                                                                          cb["successes"], cb["trials"])})
        oa, ob = overall[a], overall[b]
        cmp.append({"phantom": "all", "mode": "all",
                    "p": fisher_exact(oa["successes"], oa["trials"], ob["successes"], ob["trials"])})
        report["fisher"] = {"a": a, "b": b, "tests": cmp}
    from endolift.evaluation.transition_graph import graph_figure, transition_counts

    graphs = {}
    for label in labels:
        sessions = {ph: [r["session"] for r in results if r["policy"] == label and r["phantom"] == ph]
                    for ph in cfg.phantoms}
        counts = {ph: transition_counts(paths) for ph, paths in sessions.items()}
        graphs[label] = str(graph_figure(counts, out / f"transition_graph_{file_name(label)}.png", title=label))
    report["transition_graphs"] = graphs
    return report


def format_tables(report: dict) -> str:
    from endolift.stats import rate_cell

    cells = report["cells"]
    labels = list(report["overall"])
    cols = [(c["phantom"], c["mode"]) for c in cells if c["policy"] == labels[0]]
    head = ["policy"] + [f"{'Nav' if m == Task.NAVIGATION else 'Ret'}-{p}" for p, m in cols] + ["overall"]
    rows = []
    for label in labels:
        row = [label]
        for p, m in cols:
            c = [x for x in cells if x["policy"] == label and x["phantom"] == p and x["mode"] == m][0]
            row.append(f"{rate_cell(c['successes'], c['trials'])} ({c['successes']}/{c['trials']})")
        o = report["overall"][label]
        row.append(f"{rate_cell(o['successes'], o['trials'])} ({o['successes']}/{o['trials']})")
        rows.append(row)
    widths = [max(len(str(r[i])) for r in [head] + rows) for i in range(len(head))]
    lines = ["success % [exact 95% CI] (successes/trials)",
             "  ".join(h.ljust(w) for h, w in zip(head, widths))]
    lines += ["  ".join(str(v).ljust(w) for v, w in zip(r, widths)) for r in rows]
    conf = report.get("config", {})
    motion, yielding = conf.get("motion", "none"), conf.get("yielding_wall", False)
    if motion != "none" or yielding:
        lines.append(f"wall: motion {motion}" + (", drawn yielding" if yielding else ""))
    # a report from before gl was the default has no renderer and was drawn by PyBullet
    lines.append(f"frames: {conf.get('renderer', 'pybullet')} renderer")
    if "fisher" in report:
        f = report["fisher"]
        lines.append(f"two-sided Fisher exact, {f['a']} vs {f['b']}: " + ", ".join(
            f"{t['mode'][:3]}-{t['phantom']} p={t['p']:.3g}" for t in f["tests"]))
    return "\n".join(lines)
