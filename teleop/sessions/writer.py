"""`SessionWriter`: one HDF5 session file, written so that a crash loses at most the
last second.

The file is opened in HDF5's single-writer/multiple-reader (SWMR) mode: every dataset
exists from the start and only grows, and HDF5 orders its writes so that the file on
disk is always a consistent file. Small per-step fields are buffered and written, with
a flush, once per `flush_every_s`; a frame goes to disk as its step arrives. So a
recording killed by SIGKILL leaves a file that opens (SessionReader) and holds every
step up to the last flush. `finalize()` (safe to call twice) closes SWMR mode and adds
what only the end knows: the split masks and the step and episode counts."""

from __future__ import annotations

import datetime
import hashlib
import json
import time
from dataclasses import dataclass, field, fields
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import h5py
import hdf5plugin
import numpy as np

from teleop.sessions import schema
from teleop.errors import SessionError
from teleop.sessions.events import LogKind, Source
from teleop.sessions.splits import split_names
from twin.mode import Mode

COMPRESSORS = {
    # Blosc LZ4 + bit-shuffle: ~700 frames/s on one core for tip-camera frames, ~530 KB each
    "blosc-lz4-bitshuffle": lambda: hdf5plugin.Blosc(cname="lz4", clevel=5, shuffle=hdf5plugin.Blosc.BITSHUFFLE),
    "blosc-zstd-bitshuffle": lambda: hdf5plugin.Blosc(cname="zstd", clevel=1, shuffle=hdf5plugin.Blosc.BITSHUFFLE),
    "lzf": lambda: {"compression": "lzf"},      # h5py's own, no plugin needed to read
    "none": lambda: {},
}


def app_version() -> str:
    try:
        return version("endolift-twin")
    except PackageNotFoundError:
        return "unknown"


@dataclass(frozen=True)
class RecorderConfig:
    frames: bool = True                         # store the 480x480 tip-camera frames
    compression: str = schema.FRAME_COMPRESSIONS[0]   # filter for the frames (COMPRESSORS)
    flush_every_s: float = 1.0                  # most a crash can lose (wall-clock)
    flush_every_steps: int = 20                 # ... or this many steps, whichever first
    labels: bool = False                        # store steps/label and steps/label_other (the demonstrator's
                                                # action at each state, under its mode and under the other)

    def __post_init__(self):
        if self.compression not in COMPRESSORS:
            raise SessionError(f"unknown frame compression {self.compression!r}; choose from {sorted(COMPRESSORS)}")


@dataclass(frozen=True)
class SessionMeta:
    """What the root attributes say about the world the session was recorded in."""

    phantom: dict[str, Any]          # name, seed, params (or mesh, centerline, units)
    twin_config: dict[str, Any]
    state_names: list[str]
    control_hz: float
    calibration: dict[str, Any]
    origin: str = "twin"

    @classmethod
    def from_twin(cls, twin, phantom_seed: int = 0, phantom_params: dict | None = None) -> "SessionMeta":
        sc = twin.cfg.scope
        calib = {"mm_per_unit": sc.mm_per_unit, "deg_per_unit": sc.deg_per_unit,
                 "max_step_units": list(sc.max_step_units), "action_scale": list(schema.ACTION_SCALE)}
        params = dict(twin.phantom.params) if phantom_params is None else phantom_params   # a user's lumen: its files
        phantom = {"name": twin.phantom.name, "seed": phantom_seed, "params": params,
                   "mesh_sha256": phantom_digest(twin.phantom)}
        return cls(phantom, twin.cfg.to_dict(), twin.state_names(), twin.cfg.physics.control_hz, calib)

    @property
    def wall_moves(self) -> bool:
        """The twin's wall moves on its own: the session keeps the tip's rest positions too."""
        return (self.twin_config.get("tissue") or {}).get("motion", {}).get("kind", "none") != "none"


def phantom_digest(phantom) -> str:
    """SHA-256 of the collision mesh: replay is exact only on the same wall."""
    return hashlib.sha256(phantom.collision_path.read_bytes()).hexdigest()


@dataclass
class StepRow:
    """One control step: the frame seen, the action commanded from it, and the twin
    after the action (see docs/session_format.md for each field)."""

    episode_index: int
    frame_index: int
    wall_time: float
    action: np.ndarray
    prev_action: np.ndarray
    executed_action: np.ndarray
    clipped: bool
    motors: np.ndarray
    tip_pos: np.ndarray
    tip_quat: np.ndarray
    depth: float
    bend: np.ndarray
    contact_force: float
    tip_contact_force: float
    wall_indent: float
    state: np.ndarray
    instruction: str
    mode: str
    source: str
    human_takeover: bool = False
    frame_latency_steps: int = 0        # the age of `rgb` in control steps
    rgb: np.ndarray | None = field(default=None, repr=False)
    label: np.ndarray | None = None     # the demonstrator's action at this state (sessions with labels)
    label_other: np.ndarray | None = None   # ... and under the other axial mode
    tip_rest_pos: np.ndarray | None = None  # the tip in the still lumen (sessions of a moving wall)

    @classmethod
    def from_step(cls, before, after, *, action, state, episode_index: int, instruction: str, mode: Mode,
                  source: Source, human_takeover: bool = False, wall_time: float | None = None) -> "StepRow":
        """`before`: the observation the action was chosen from (its frame is stored);
        `after`: what `Twin.step(action)` returned."""
        return cls(episode_index=episode_index, frame_index=before.step,
                   wall_time=time.time() if wall_time is None else wall_time,
                   action=np.asarray(action, dtype=np.float64), prev_action=before.action,
                   executed_action=after.action, clipped=after.clipped, motors=after.motors,
                   tip_pos=after.tip_pos_m, tip_quat=after.tip_quat_xyzw, depth=after.depth_mm,
                   bend=after.bend_deg, contact_force=after.contact_force_n,
                   tip_contact_force=after.tip_contact_force_n, wall_indent=after.wall_indent_mm,
                   state=state, instruction=instruction, mode=Mode(mode).value, source=Source(source).value,
                   human_takeover=human_takeover, frame_latency_steps=before.frame_latency_steps, rgb=before.rgb,
                   tip_rest_pos=after.tip_rest_m)


def _shape(entry: schema.Entry, n_state: int) -> tuple:
    """Per-row shape with the state length filled in."""
    return tuple(n_state if d == "S" else d for d in entry.shape)


LABELS = ("steps/label", "steps/label_other")      # stored together, only with RecorderConfig.labels
REST = ("steps/tip_rest_pos", "episodes/initial_tip_rest_pos")    # only when the wall moves

# the array fields of a StepRow, validated against the schema's shapes (the frame on its own)
_ARRAY_STEPS = [(e.name.split("/", 1)[1], e) for e in schema.STEPS
                if e.shape and not e.optional and e.name.split("/", 1)[1] in {f.name for f in fields(StepRow)}]


class SessionWriter:
    """Write one session. Use `SessionWriter.create(path, meta)` as a context manager,
    or call `finalize()` in a `finally`."""

    def __init__(self, file: h5py.File, path: Path, meta: SessionMeta, cfg: RecorderConfig):
        self._f, self.path, self.meta, self.cfg = file, path, meta, cfg
        self._n_state = len(meta.state_names)
        self._steps: list[StepRow] = []
        self._episode_rows: list[dict] = []
        self._events: list[dict] = []
        self.num_steps = 0            # rows handed to append()
        self.num_episodes = 0
        self._last_flush = time.monotonic()
        self._finalized = False
        self.flushes = 0
        # each group's columns looked up once: at a flush h5py's lookups of 25 datasets,
        # their shapes and dtypes cost as much as the writes (a 20-step flush 12.3 -> 6.5 ms)
        self._columns = {g: [(name, d, d.dtype) for name, d in file[g].items() if name != "rgb"]
                         for g in ("episodes", "events", "steps")}
        self._rows = dict.fromkeys(self._columns, 0)       # rows written to each group

    @classmethod
    def create(cls, path: str | Path, meta: SessionMeta, cfg: RecorderConfig | None = None,
               overwrite: bool = False) -> "SessionWriter":
        cfg = cfg or RecorderConfig()
        path = Path(path)
        if path.exists() and not overwrite:
            raise SessionError(f"{path} exists; refusing to overwrite a recording (choose another name)")
        if not path.parent.is_dir():
            raise SessionError(f"folder {path.parent} does not exist")
        f = h5py.File(path, "w", libver="latest")
        try:
            cls._declare(f, meta, cfg)
            f.swmr_mode = True            # from here on the file only grows
        except Exception:
            f.close()
            raise
        return cls(f, path, meta, cfg)

    @staticmethod
    def _declare(f: h5py.File, meta: SessionMeta, cfg: RecorderConfig) -> None:
        a = f.attrs
        a["format"], a["format_version"] = schema.FORMAT_NAME, schema.FORMAT_VERSION
        a["app_version"] = app_version()
        a["created"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        a["origin"] = meta.origin
        a["env_args"] = json.dumps({"env_name": "EndoLIFTTwin", "env_version": app_version(), "type": meta.origin,
                                    "env_kwargs": {"phantom": meta.phantom, "config": meta.twin_config}})
        a["phantom"] = json.dumps(meta.phantom)
        a["twin_config"] = json.dumps(meta.twin_config, sort_keys=True)
        a["calibration"] = json.dumps(meta.calibration)
        a["control_hz"] = float(meta.control_hz)
        a["state_names"] = json.dumps(meta.state_names)
        a["has_frames"] = bool(cfg.frames)
        a["frame_compression"] = cfg.compression if cfg.frames else "none"
        n_state = len(meta.state_names)
        for e in schema.ALL:
            if ((e.name == "steps/rgb" and not cfg.frames) or (e.name in LABELS and not cfg.labels)
                    or (e.name in REST and not meta.wall_moves)):
                continue
            shape = _shape(e, n_state)
            dtype = h5py.string_dtype() if e.dtype == schema.STR else np.dtype(e.dtype)
            if e.name == "steps/rgb":
                kw = COMPRESSORS[cfg.compression]()
                chunks = (1, *shape)          # one chunk per frame: random access for the loader
            else:
                # per-step numbers, deflated; a chunk holds one flush, so each is written once
                # (a chunk rewritten at every flush would leave its old copies as dead space)
                kw = {"compression": "gzip", "compression_opts": 4, "shuffle": True}
                chunks = (cfg.flush_every_steps, *shape)
            d = f.create_dataset(e.name, shape=(0, *shape), maxshape=(None, *shape), chunks=chunks,
                                 dtype=dtype, **kw)
            d.attrs["unit"], d.attrs["doc"] = e.unit, e.doc

    # -- writing ---------------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._finalized:
            raise SessionError(f"{self.path} is finalized; open a new SessionWriter to record more")

    def begin_episode(self, *, seed: int, options: dict | None, kind: str, target: int,
                      initial_state: np.ndarray, initial_tip_pos: np.ndarray,
                      initial_tip_rest_pos: np.ndarray | None = None, wall_time: float | None = None) -> int:
        self._check_open()
        state = np.asarray(initial_state, dtype=np.float64)
        if state.shape != (self._n_state,):
            raise SessionError(f"initial_state has shape {state.shape}, the session declares ({self._n_state},)")
        idx = self.num_episodes
        self._episode_rows.append(dict(seed=int(seed), reset_options=json.dumps(options or {}), kind=kind,
                                       target=int(target), initial_state=state,
                                       initial_tip_pos=np.asarray(initial_tip_pos, dtype=np.float64),
                                       initial_tip_rest_pos=np.asarray(initial_tip_pos if initial_tip_rest_pos is None
                                                                       else initial_tip_rest_pos, dtype=np.float64),
                                       start_wall_time=time.time() if wall_time is None else wall_time))
        self.num_episodes += 1
        self.log(LogKind.EPISODE_START, {"episode": idx, "kind": kind, "seed": int(seed), "target": int(target)})
        return idx

    def log(self, kind: LogKind, data: dict | None = None, wall_time: float | None = None) -> None:
        self._check_open()
        self._events.append(dict(wall_time=time.time() if wall_time is None else wall_time, step=self.num_steps,
                                 episode_index=self.num_episodes - 1, kind=LogKind(kind).value,
                                 data=json.dumps(data or {})))

    def append(self, row: StepRow) -> None:
        self._check_open()
        self._validate(row)
        if self.cfg.frames:
            # looked up at each step: a dataset held open keeps its frame in the chunk cache,
            # to be compressed and written at the flush instead of now
            d = self._f["steps/rgb"]
            d.resize(self.num_steps + 1, axis=0)
            d[self.num_steps] = row.rgb
        row.rgb = None                      # the buffer keeps only the small fields
        self._steps.append(row)
        self.num_steps += 1
        if (len(self._steps) >= self.cfg.flush_every_steps
                or time.monotonic() - self._last_flush >= self.cfg.flush_every_s):
            self.flush()

    def _validate(self, row: StepRow) -> None:
        if not 0 <= row.episode_index < self.num_episodes:
            raise SessionError(f"step for episode {row.episode_index}, but {self.num_episodes} episodes begun")
        for name, e in _ARRAY_STEPS:
            shape = _shape(e, self._n_state)
            v = np.asarray(getattr(row, name))
            if v.shape != shape:
                raise SessionError(f"step field {name} has shape {v.shape}, expected {shape}")
            if not np.all(np.isfinite(v)):
                raise SessionError(f"step field {name} is not finite: {v.tolist()}")
        if not row.instruction:
            raise SessionError("step has an empty instruction")
        if self.meta.wall_moves:
            v = None if row.tip_rest_pos is None else np.asarray(row.tip_rest_pos, dtype=np.float64)
            if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
                raise SessionError(f"this session's wall moves: each step needs a finite [3] tip_rest_pos, got {v}")
        if self.cfg.labels:
            for name in (e.split("/", 1)[1] for e in LABELS):
                v = getattr(row, name)
                v = None if v is None else np.asarray(v, dtype=np.float64)
                if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
                    raise SessionError(f"this session records labels: each step needs a finite [3] {name}, got {v}")
        if self.cfg.frames:
            if row.rgb is None or row.rgb.shape != schema.FRAME_SHAPE or row.rgb.dtype != np.uint8:
                got = None if row.rgb is None else (row.rgb.shape, row.rgb.dtype)
                raise SessionError(f"this session records frames: each step needs a {schema.FRAME_SHAPE} uint8 "
                                   f"frame, got {got}")

    def flush(self) -> None:
        """Write everything buffered, then make it durable for readers (and crashes)."""
        self._check_open()
        self._write_rows("episodes", self._episode_rows)
        self._write_rows("events", self._events)
        self._write_rows("steps", [self._step_dict(r) for r in self._steps])
        self._steps, self._episode_rows, self._events = [], [], []
        self._f.flush()
        self._last_flush = time.monotonic()
        self.flushes += 1

    def _step_dict(self, r: StepRow) -> dict:
        d = {f.name: getattr(r, f.name) for f in fields(StepRow) if f.name != "rgb"}
        d["timestamp"] = r.frame_index / self.meta.control_hz
        d["action_norm"] = np.asarray(r.action) / np.asarray(schema.ACTION_SCALE)
        return d

    def _write_rows(self, group: str, rows: list[dict]) -> None:
        if not rows:
            return
        n = self._rows[group]
        if group == "steps":
            for i, r in enumerate(rows):
                r["index"] = n + i
        for name, d, dtype in self._columns[group]:
            values = [r[name] for r in rows]
            d.resize(n + len(rows), axis=0)
            d[n:] = values if dtype.kind == "O" else np.asarray(values, dtype=dtype)
        self._rows[group] = n + len(rows)

    def finalize(self) -> None:
        """Flush, leave SWMR mode, write the split masks and counts. Safe to call twice."""
        if self._finalized:
            return
        try:
            self.flush()
        finally:
            self._f.close()
            self._finalized = True
        with h5py.File(self.path, "r+") as f:        # masks of this file's own episodes
            names = [schema.episode_name(i) for i in range(self.num_episodes)]
            for split, members in split_names(names).items():
                f.create_dataset(f"mask/{split}", data=np.array(members, dtype="S"))
            f["mask"].attrs["doc"] = "episode-level 90/5/5 split with seed 42 of this file's episodes"
            f.attrs["num_steps"], f.attrs["num_episodes"] = self.num_steps, self.num_episodes
            f.attrs["complete"] = True

    def __enter__(self) -> "SessionWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.finalize()
