"""`SessionReader`: random-access, read-only view of a session file. It never writes.

Files cut short by a crash (no `complete` attribute, still flagged as open by SWMR)
open too: the reader then shows every step up to the writer's last flush."""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import h5py
import hdf5plugin  # noqa: F401  (registers the Blosc filter the frames are stored with)
import numpy as np

from teleop.sessions import schema
from teleop.errors import SessionError


@dataclass(frozen=True)
class Episode:
    """One episode's rows: the per-step arrays (frames excluded) plus its start record."""

    index: int
    start: int                      # first row in steps/
    length: int
    seed: int
    reset_options: dict
    kind: str
    target: int
    initial_state: np.ndarray
    initial_tip_pos: np.ndarray
    steps: dict[str, np.ndarray]    # name -> [length, ...] (strings decoded)
    initial_tip_rest_pos: np.ndarray | None = None     # sessions of a moving wall

    def rest_positions(self) -> np.ndarray:
        """[length + 1, 3] the tip in the still lumen before the first step and after each
        (the recorded positions, where the wall stood still)."""
        if "tip_rest_pos" in self.steps:
            return np.concatenate([self.initial_tip_rest_pos[None], self.steps["tip_rest_pos"]])
        return np.concatenate([self.initial_tip_pos[None], self.steps["tip_pos"]])

    @property
    def name(self) -> str:
        return schema.episode_name(self.index)


class SessionReader:
    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise SessionError(f"session file {self.path} does not exist")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as e:
            if "already open for write" not in str(e):
                raise SessionError(f"{self.path} is not a readable HDF5 file ({e})") from None
            # the writer died in SWMR mode: its flags are still set, its data is consistent
            self._f = h5py.File(self.path, "r", swmr=True)
        try:
            self._check_format()
        except Exception:
            self._f.close()
            raise

    def _check_format(self) -> None:
        a = self._f.attrs
        if a.get("format") != schema.FORMAT_NAME:
            raise SessionError(f"{self.path} is not an endolift-twin session (format attribute {a.get('format')!r})")
        ver = str(a.get("format_version", "?"))
        if int(ver.split(".")[0]) != schema.MAJOR:
            raise SessionError(f"{self.path} has session format {ver}; this version reads {schema.MAJOR}.x "
                               f"(upgrade endolift-twin)")
        for e in schema.ALL:
            if e.name not in self._f:
                if e.optional:
                    continue
                raise SessionError(f"{self.path} lacks {e.name}, required by format {ver}")
            d = self._f[e.name]
            want_kind = "O" if e.dtype == schema.STR else np.dtype(e.dtype).kind
            if d.dtype.kind != want_kind:
                raise SessionError(f"{self.path}: {e.name} has dtype {d.dtype}, format {ver} says {e.dtype}")

    # -- metadata ---------------------------------------------------------------------------------
    @cached_property
    def attrs(self) -> dict:
        """Root attributes, JSON ones decoded."""
        out = {}
        for k, v in self._f.attrs.items():
            if isinstance(v, str) and v[:1] in "{[":
                v = json.loads(v)
            out[k] = v.item() if isinstance(v, np.generic) else v
        return out

    @property
    def complete(self) -> bool:
        return bool(self._f.attrs.get("complete", False))

    @property
    def has_frames(self) -> bool:
        return "steps/rgb" in self._f

    @property
    def has_labels(self) -> bool:
        """Whether steps/label exists (the demonstrator's action at each state)."""
        return "steps/label" in self._f

    @property
    def has_counterfactual_labels(self) -> bool:
        """Whether steps/label_other exists (the demonstrator's action under the other mode)."""
        return "steps/label_other" in self._f

    @cached_property
    def num_steps(self) -> int:
        """Rows present in every per-step dataset (after a crash some may run ahead)."""
        return min(d.shape[0] for d in self._f["steps"].values())

    @cached_property
    def _episode_index(self) -> np.ndarray:
        return self._f["steps/episode_index"][: self.num_steps]

    @cached_property
    def num_episodes(self) -> int:
        """Episodes with a start record and at least one step."""
        n = min(d.shape[0] for d in self._f["episodes"].values())
        return min(n, int(self._episode_index.max()) + 1 if self.num_steps else 0)

    def masks(self) -> dict[str, list[str]]:
        """robomimic-style split lists (empty for an interrupted recording)."""
        if "mask" not in self._f:
            return {}
        return {k: [x.decode() for x in d[()]] for k, d in self._f["mask"].items()}

    def events(self) -> list[dict]:
        g = self._f["events"]
        n = min(d.shape[0] for d in g.values())
        cols = {k: d[:n] for k, d in g.items()}
        return [{"wall_time": float(cols["wall_time"][i]), "step": int(cols["step"][i]),
                 "episode_index": int(cols["episode_index"][i]), "kind": cols["kind"][i].decode(),
                 "data": json.loads(cols["data"][i])} for i in range(n)]

    # -- data ---------------------------------------------------------------------------------------
    def episode_bounds(self, index: int) -> tuple[int, int]:
        rows = np.flatnonzero(self._episode_index == index)
        if not 0 <= index < self.num_episodes or rows.size == 0:
            raise SessionError(f"{self.path} has no episode {index} (it has {self.num_episodes})")
        return int(rows[0]), int(rows[-1]) + 1

    def episode(self, index: int) -> Episode:
        a, b = self.episode_bounds(index)
        steps = {}
        for name, d in self._f["steps"].items():
            if name == "rgb":
                continue
            v = d[a:b]
            steps[name] = np.array([x.decode() for x in v]) if d.dtype.kind == "O" else v
        ep = self._f["episodes"]
        return Episode(index, a, b - a, int(ep["seed"][index]), json.loads(ep["reset_options"][index]),
                       ep["kind"][index].decode(), int(ep["target"][index]), ep["initial_state"][index],
                       ep["initial_tip_pos"][index], steps,
                       ep["initial_tip_rest_pos"][index] if "initial_tip_rest_pos" in ep else None)

    def column(self, name: str) -> np.ndarray:
        """A whole per-step dataset (not frames), strings decoded."""
        d = self._f[f"steps/{name}"]
        v = d[: self.num_steps]
        return np.array([x.decode() for x in v]) if d.dtype.kind == "O" else v

    def frame(self, row: int) -> np.ndarray:
        """The [480, 480, 3] uint8 frame of one step (global row)."""
        if not self.has_frames:
            raise SessionError(f"{self.path} was recorded without frames")
        if not 0 <= row < self.num_steps:
            raise SessionError(f"{self.path} has no step {row} (it has {self.num_steps})")
        return self._f["steps/rgb"][row]

    def append(self, *_, **__):
        raise SessionError(f"{self.path} is open for reading; write sessions with SessionWriter")

    begin_episode = log = finalize = append

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "SessionReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
