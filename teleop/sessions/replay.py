"""Replay a session against the twin: restore each episode's recorded initial state,
re-drive the twin with the recorded actions and measure, step by step, how far the
replay departs from the recording (tip position in mm, bend in degrees, and the frame
when asked). A twin session replays with zero deviation."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from teleop.errors import SessionError
from teleop.sessions.reader import Episode, SessionReader
from teleop.sessions.writer import phantom_digest
from twin.config import TwinConfig
from twin.phantoms.custom import LumenFiles


@dataclass(frozen=True)
class Drift:
    """The first step where a quantity passed its tolerance."""

    episode: int
    step: int                  # frame_index in the episode
    quantity: str              # "tip position", "bend", "frame"
    value: float
    tolerance: float
    unit: str

    def describe(self) -> str:
        return (f"episode {self.episode}, step {self.step}: {self.quantity} drifted {self.value:.6g} {self.unit} "
                f"from the recording (tolerance {self.tolerance:g} {self.unit})")


@dataclass
class EpisodeReplay:
    episode: int
    steps: int
    max_tip_dev_mm: float
    max_bend_dev_deg: float
    max_motor_dev_units: float
    max_frame_dev: float | None            # largest |pixel difference| (0..255), when frames were compared
    first_drift: Drift | None
    tip_dev_mm: np.ndarray = field(repr=False)


@dataclass
class ReplayReport:
    session: str
    tolerance_mm: float
    bend_tolerance_deg: float
    episodes: list[EpisodeReplay]
    frame_tolerance: float = 0.0            # grey levels, when frames were compared

    @property
    def max_tip_dev_mm(self) -> float:
        return max((e.max_tip_dev_mm for e in self.episodes), default=0.0)

    @property
    def max_bend_dev_deg(self) -> float:
        return max((e.max_bend_dev_deg for e in self.episodes), default=0.0)

    @property
    def first_drift(self) -> Drift | None:
        return next((e.first_drift for e in self.episodes if e.first_drift is not None), None)

    @property
    def ok(self) -> bool:
        return self.first_drift is None

    def to_dict(self) -> dict:
        eps = []
        for e in self.episodes:
            d = {k: v for k, v in asdict(e).items() if k != "tip_dev_mm"}
            d["first_drift"] = e.first_drift.describe() if e.first_drift else None
            eps.append(d)
        return {"session": self.session, "ok": self.ok, "max_tip_dev_mm": self.max_tip_dev_mm,
                "max_bend_dev_deg": self.max_bend_dev_deg, "tolerance_mm": self.tolerance_mm,
                "bend_tolerance_deg": self.bend_tolerance_deg, "frame_tolerance": self.frame_tolerance,
                "steps": sum(e.steps for e in self.episodes),
                "first_drift": self.first_drift.describe() if self.first_drift else None, "episodes": eps}


def twin_for(reader: SessionReader, render: bool):
    """A twin built like the one that recorded the session."""
    from twin.sim import Twin

    ph = reader.attrs["phantom"]
    try:
        cfg = TwinConfig.from_dict(reader.attrs["twin_config"])
    except (ValueError, TypeError) as e:
        raise SessionError(f"{reader.path}: twin configuration does not fit this version ({e})") from None
    params = ph.get("params") or {}
    if "mesh" in params:            # recorded in a user's lumen: the same files again
        lumen = LumenFiles(params["mesh"], params["centerline"], params.get("units", "mm"))
        for f in (lumen.mesh, lumen.centerline):
            if not Path(f).is_file():
                raise SessionError(f"{reader.path}: recorded in a user's lumen, and its file {f} is not here "
                                   "(replay needs the mesh and centerline it was recorded on)")
        return Twin(lumen.load(), cfg, render=render)
    return Twin(ph["name"], cfg, render=render, phantom_seed=int(ph.get("seed", 0)), phantom_params=params or None)


def replay_episode(twin, reader: SessionReader, ep: Episode, tolerance_mm: float, bend_tolerance_deg: float,
                   frames: bool, bar=None, before_step=None, frame_tolerance: float = 0.0,
                   render: bool | None = None) -> EpisodeReplay:
    """`before_step(i, obs)`, if given, sees each step's state before its action is
    replayed (e.g. to label it). `render` (default: `frames`) renders every step's frame
    for it without comparing, e.g. to see a session recorded without frames."""
    render = frames if render is None else render
    twin.reset(seed=ep.seed, options=ep.reset_options)
    obs = twin.set_state(ep.initial_state)
    s = ep.steps
    tip_dev, bend_dev, motor_dev, frame_dev = [], [], [], []
    drift = None

    def check(quantity, value, tol, unit, step):
        nonlocal drift
        if drift is None and value > tol:
            drift = Drift(ep.index, step, quantity, float(value), tol, unit)

    check("initial tip position", np.linalg.norm(obs.tip_pos_m - ep.initial_tip_pos) * 1e3, tolerance_mm, "mm", 0)
    for i in range(ep.length):
        if frames:
            diff = np.abs(obs.rgb.astype(np.int16) - reader.frame(ep.start + i).astype(np.int16)).max()
            frame_dev.append(float(diff))
            check("frame", diff, frame_tolerance, "grey levels", i)
        if before_step is not None:
            before_step(i, obs)
        obs = twin.step(s["action"][i], render=render)
        tip_dev.append(np.linalg.norm(obs.tip_pos_m - s["tip_pos"][i]) * 1e3)
        bend_dev.append(float(np.abs(obs.bend_deg - s["bend"][i]).max()))
        motor_dev.append(float(np.abs(obs.motors - s["motors"][i]).max()))
        check("tip position", tip_dev[-1], tolerance_mm, "mm", i)
        check("bend", bend_dev[-1], bend_tolerance_deg, "deg", i)
        if bar is not None:
            bar.update(1)
    return EpisodeReplay(ep.index, ep.length, float(max(tip_dev, default=0.0)), float(max(bend_dev, default=0.0)),
                         float(max(motor_dev, default=0.0)), float(max(frame_dev)) if frames else None, drift,
                         np.asarray(tip_dev))


def replay_session(path: str | Path, *, episodes: list[int] | None = None, tolerance_mm: float = 0.0,
                   bend_tolerance_deg: float = 0.0, frames: bool | None = False, frame_tolerance: float = 0.0,
                   progress: bool = False) -> ReplayReport:
    """Replay the chosen episodes (default all). `frames` also renders every frame and
    compares it with the recorded one, to `frame_tolerance` grey levels in any pixel; None:
    when the session has frames. On the machine type that recorded them frames replay
    exactly; Mesa's llvmpipe compiles its rasteriser for the CPU it runs on, and on another
    CPU type a pixel may round one grey level the other way."""
    with SessionReader(path) as reader:
        frames = reader.has_frames if frames is None else frames
        if reader.attrs.get("origin") != "twin":
            raise SessionError(f"{path} was recorded on the {reader.attrs.get('origin')} robot; "
                               "replay re-drives twin sessions")
        if frames and not reader.has_frames:
            raise SessionError(f"{path} was recorded without frames; replay it without --frames")
        chosen = list(range(reader.num_episodes)) if episodes is None else episodes
        eps = [reader.episode(k) for k in chosen]
        twin = twin_for(reader, render=frames)
        bar = tqdm(total=sum(e.length for e in eps), desc=f"replay {Path(path).name}", unit="step",
                   disable=not progress)
        recorded = reader.attrs["phantom"].get("mesh_sha256")
        if recorded is not None and recorded != phantom_digest(twin.phantom):
            twin.close()
            bar.close()
            raise SessionError(f"{path}: the {twin.phantom.name} phantom built here is not the mesh the session was "
                               "recorded on (mesh digest differs); an exact replay needs the same wall")
        try:
            results = [replay_episode(twin, reader, e, tolerance_mm, bend_tolerance_deg, frames, bar,
                                      frame_tolerance=frame_tolerance) for e in eps]
        finally:
            twin.close()
            bar.close()
    return ReplayReport(str(path), tolerance_mm, bend_tolerance_deg, results, frame_tolerance)
