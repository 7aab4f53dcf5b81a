"""Real-robot sessions: the schema of what the platform logs, and its writer and reader.

The real host loop runs at 20 Hz, but its streams are not one table: camera frames and
motor commands carry their own timestamps (inference is asynchronous, frames jitter
and drop), so a real session keeps them apart and `compare` aligns them:

    camera/timestamp   float64 (N,)           s, session clock      when the frame was captured
    camera/rgb         uint8   (N, 480, 480, 3)                      tip-camera frames
    commands/timestamp float64 (M,)           s, session clock      when the targets were sent
    commands/motors    float64 (M, 4)         motor units           M1..M4 targets (serial bridge)
    commands/action_norm float32 (M, 3)       -                     policy's normalized action (NaN: not the policy)
    commands/instruction str (M,)             -                     active instruction ('' if none)
    commands/source    str     (M,)           -                     teleop, policy, ...
    commands/human_takeover bool (M,)         -                     the operator took over at this command
    events/timestamp, events/kind, events/data (JSON)               triggers, switches, takeovers
    camera/fov_mask    bool    (480, 480)     optional              where the endoscope's image is
    extra/NAME         str     (R,)           optional              a CSV column outside this schema, per CSV row

Root attributes: format 'endolift-real-session', format_version 'MAJOR.MINOR',
control_hz, phantom (name, or '' when unknown), start_depth_mm, start_bend_deg [ud, lr],
robot (free text), optionally camera_transform (JSON: the source frame size and the
square cut from it, see field_of_view.py). The writer validates the shapes first; a
reader refuses another format or a newer major version, and imports a truncated session
up to where its streams stop agreeing, saying so."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from teleop.errors import SessionError

REAL_FORMAT = "endolift-real-session"
REAL_VERSION = "1.0"
CAMERA = ("camera/timestamp", "camera/rgb")
COMMANDS = ("commands/timestamp", "commands/motors", "commands/action_norm", "commands/instruction",
            "commands/source", "commands/human_takeover")


class FrameFile:
    """A session file's first `n` frames, each read from the file when indexed: a
    five-minute session's frames are 4 GB, and `compare` needs only one at a time.
    Indexes and slices as the in-memory array would; pickles as its path."""

    def __init__(self, path: Path, n: int, frame_shape: tuple[int, ...]):
        self.path, self.shape, self.dtype = Path(path), (int(n), *frame_shape), np.dtype(np.uint8)
        self._file = None

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, k):
        n = len(self)
        if isinstance(k, slice):
            lo, hi, step = k.indices(n)
            return self._read(slice(lo, max(lo, hi), step)) if step > 0 else np.asarray(self)[k]
        k = int(k)
        if not -n <= k < n:
            raise IndexError(f"frame {k} of a session with {n}")
        return self._read(k % n)

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self[:], dtype=dtype)

    def __getstate__(self):
        return {"path": self.path, "shape": self.shape, "dtype": self.dtype, "_file": None}

    def _read(self, k) -> np.ndarray:
        try:
            if self._file is None:
                self._file = h5py.File(self.path, "r")
            return self._file["camera/rgb"][k]
        except (OSError, KeyError) as e:
            raise SessionError(f"{self.path}: camera/rgb frame {k} cannot be read ({e})") from None


@dataclass
class RealSession:
    camera_t: np.ndarray                  # (N,) s
    frames: np.ndarray | FrameFile        # (N, H, W, 3) uint8: in memory, or read when indexed (`read_real`)
    command_t: np.ndarray                 # (M,) s
    motors: np.ndarray                    # (M, 4) motor units
    instruction: np.ndarray               # (M,) str
    source: np.ndarray                    # (M,) str
    human_takeover: np.ndarray            # (M,) bool
    action_norm: np.ndarray | None = None  # (M, 3); NaN rows where the policy did not drive
    events: list[dict] = field(default_factory=list)     # {timestamp, kind, data}
    control_hz: float = 20.0
    phantom: str = ""
    start_depth_mm: float = 0.0
    start_bend_deg: tuple[float, float] = (0.0, 0.0)
    robot: str = ""
    notes: list[str] = field(default_factory=list)      # what the reader had to cut
    fov_mask: np.ndarray | None = None    # (480, 480) bool: where the endoscope's image is (None: everywhere)
    view_transform: str = ""              # JSON: how import mapped the camera's frames to the 480x480 view
    extra: dict[str, np.ndarray] = field(default_factory=dict)   # CSV columns outside the schema, per CSV row


def validate(s: RealSession) -> None:
    """The schema above, checked before anything is written."""
    n, m = len(s.camera_t), len(s.command_t)
    want = {"camera/rgb": (np.shape(s.frames), (n, 480, 480, 3)), "commands/motors": (np.shape(s.motors), (m, 4))}
    for name, arr in (("commands/instruction", s.instruction), ("commands/source", s.source),
                      ("commands/human_takeover", s.human_takeover)):
        want[name] = (np.shape(arr), (m,))
    if s.action_norm is not None:
        want["commands/action_norm"] = (np.shape(s.action_norm), (m, 3))
    if s.fov_mask is not None:
        want["camera/fov_mask"] = (np.shape(s.fov_mask), (480, 480))
    for name, (got, expected) in want.items():
        if tuple(got) != expected:
            raise SessionError(f"{name} has shape {tuple(got)}, the real-session schema needs {expected}"
                               + (" (import maps other frame sizes to the 480x480 view)" if name == "camera/rgb" else ""))
    if np.asarray(s.frames).dtype != np.uint8:
        raise SessionError(f"camera/rgb is {np.asarray(s.frames).dtype}, the real-session schema needs uint8")


def write_real(path: str | Path, s: RealSession) -> Path:
    path = Path(path)
    if path.exists():
        raise SessionError(f"{path} exists; refusing to overwrite a session")
    validate(s)
    path.parent.mkdir(parents=True, exist_ok=True)
    strs = h5py.string_dtype()
    m = len(s.command_t)
    with h5py.File(path, "w") as f:
        f.attrs.update(format=REAL_FORMAT, format_version=REAL_VERSION, control_hz=s.control_hz, phantom=s.phantom,
                       start_depth_mm=s.start_depth_mm, start_bend_deg=np.asarray(s.start_bend_deg, float),
                       robot=s.robot)
        f["camera/timestamp"] = np.asarray(s.camera_t, float)
        f.create_dataset("camera/rgb", data=np.asarray(s.frames, np.uint8), chunks=(1, *np.shape(s.frames)[1:]),
                         compression="gzip", compression_opts=4, shuffle=True)
        f["commands/timestamp"] = np.asarray(s.command_t, float)
        f["commands/motors"] = np.asarray(s.motors, float)
        an = s.action_norm if s.action_norm is not None else np.full((m, 3), np.nan)
        f["commands/action_norm"] = np.asarray(an, np.float32)
        f.create_dataset("commands/instruction", data=[str(x) for x in s.instruction], dtype=strs)
        f.create_dataset("commands/source", data=[str(x) for x in s.source], dtype=strs)
        f["commands/human_takeover"] = np.asarray(s.human_takeover, bool)
        f["events/timestamp"] = np.array([e["timestamp"] for e in s.events], float)
        f.create_dataset("events/kind", data=[e["kind"] for e in s.events], dtype=strs)
        f.create_dataset("events/data", data=[json.dumps(e.get("data", {})) for e in s.events], dtype=strs)
        if s.fov_mask is not None:
            f["camera/fov_mask"] = np.asarray(s.fov_mask, bool)
        if s.view_transform:
            f.attrs["camera_transform"] = s.view_transform
        for name, col in s.extra.items():
            f.create_dataset(f"extra/{name}", data=[str(x) for x in col], dtype=strs)
    return path


def _increasing_prefix(t: np.ndarray) -> int:
    """Length of the leading run of finite, strictly increasing times."""
    bad = np.flatnonzero(~np.isfinite(t) | np.concatenate([[False], np.diff(t) <= 0]))
    return int(bad[0]) if bad.size else len(t)


def read_real(path: str | Path, frames_in_memory: bool = True) -> RealSession:
    """The session; its frames in memory, or with `frames_in_memory=False` read from the
    file as they are indexed (`FrameFile`, for long sessions); see the module doc for the
    checks."""
    path = Path(path)
    if not path.is_file():
        raise SessionError(f"{path} does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise SessionError(f"{path} is not a real-robot session (HDF5 cannot open it: {e})") from None
    with f:
        if f.attrs.get("format") != REAL_FORMAT:
            raise SessionError(f"{path} is not a real-robot session (format {f.attrs.get('format')!r}, "
                               f"expected {REAL_FORMAT!r})")
        version = str(f.attrs.get("format_version", "?"))
        if version.split(".")[0] != REAL_VERSION.split(".")[0]:
            raise SessionError(f"{path}: real-session schema version {version} is not supported "
                               f"(this reader: {REAL_VERSION})")
        missing = [k for k in CAMERA + COMMANDS if k not in f]
        if missing:
            raise SessionError(f"{path}: missing {', '.join(missing)}")
        notes = []
        cam_t, cmd_t = f["camera/timestamp"][:], f["commands/timestamp"][:]
        n = min(len(cam_t), f["camera/rgb"].shape[0], _increasing_prefix(cam_t))
        m = min([len(cmd_t), _increasing_prefix(cmd_t)] + [f[k].shape[0] for k in COMMANDS[1:]])
        if n < max(len(cam_t), f["camera/rgb"].shape[0]):
            notes.append(f"camera streams stop agreeing at frame {n} (of {max(len(cam_t), f['camera/rgb'].shape[0])}):"
                         f" imported up to there")
        if m < len(cmd_t):
            notes.append(f"command streams stop agreeing at command {m} (of {len(cmd_t)}): imported up to there")
        if n == 0 or m == 0:
            raise SessionError(f"{path}: no usable {'frames' if n == 0 else 'commands'} (streams cannot be aligned)")
        cam_t, cmd_t = cam_t[:n], cmd_t[:m]
        if cam_t[-1] < cmd_t[0] or cmd_t[-1] < cam_t[0]:
            raise SessionError(f"{path}: camera ({cam_t[0]:.2f}-{cam_t[-1]:.2f} s) and commands "
                               f"({cmd_t[0]:.2f}-{cmd_t[-1]:.2f} s) do not overlap in time: streams cannot be aligned")
        dec = lambda d: np.array([x.decode() if isinstance(x, bytes) else str(x) for x in d[:m]])   # noqa: E731
        ev_t = f["events/timestamp"][:] if "events/timestamp" in f else np.zeros(0)
        events = [{"timestamp": float(t), "kind": k.decode() if isinstance(k, bytes) else str(k),
                   "data": json.loads(d)} for t, k, d in zip(ev_t, f["events/kind"][:], f["events/data"][:])] \
            if "events/kind" in f else []
        a = f.attrs
        frames = f["camera/rgb"][:n] if frames_in_memory else FrameFile(path, n, f["camera/rgb"].shape[1:])
        return RealSession(cam_t, frames, cmd_t, f["commands/motors"][:m].astype(float),
                           dec(f["commands/instruction"]), dec(f["commands/source"]),
                           f["commands/human_takeover"][:m].astype(bool), f["commands/action_norm"][:m], events,
                           float(a.get("control_hz", 20.0)), str(a.get("phantom", "")),
                           float(a.get("start_depth_mm", 0.0)), tuple(np.asarray(a.get("start_bend_deg", (0, 0)),
                                                                                 float)), str(a.get("robot", "")),
                           notes, f["camera/fov_mask"][:].astype(bool) if "camera/fov_mask" in f else None,
                           str(a.get("camera_transform", "")))
