"""Training data: a folder of session files -> (frame, instruction, previous action,
next H actions with a horizon mask) samples, normalized with the paper's per-axis
scales [60, 150, 150], on the paper's episode-level 90/5/5 split with seed 42.

The horizon mask marks chunk steps that exist and that were commanded under the same
instruction as the frame: past an episode's end, or past an instruction switch (a
trigger mid-advance), the target is not what the frame's instruction asks for.

The targets are the demonstrator's actions: a session that stores the demonstrator's
label for each step (DAgger rounds, where the policy drove) is trained on the labels,
any other on what was commanded. With `counterfactual`, a frame whose session also
stores the demonstrator's action under the other axial mode (`steps/label_other`) is a
second sample: the other mode's instruction and that label, for the chunk's first
`counterfactual_steps` (later states are where the actual instruction led). The same
frame and state then ask for opposite actions, so the instruction is the only way to
tell them apart: a policy cannot read the mode off its previous action or proprioception.
With `proprio` the state also holds the robot's
proprioception at the frame (`endolift.policy.proprio`), with `route` then the route cue
at the frame (`twin.route`, from the recorded tip pose and the session's phantom). Frames come from a cache at
the policy's resolution (`frame_cache`), decoded once per session."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from endolift.policy.proprio import proprio_vector
from endolift.training.frame_cache import cached_frames
from teleop.errors import SessionError
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION
from teleop.sessions.schema import ACTION_SCALE, episode_name
from teleop.sessions.reader import SessionReader
from teleop.sessions.splits import SPLITS, split_names
from twin.policy_frame import policy_frame


@dataclass(frozen=True)
class LoaderConfig:
    horizon: int = 32                           # H, actions per chunk
    image_size: int | None = 224                # the policy input (PaliGemma 2 at 224); None keeps 480
    action_scale: tuple[float, float, float] = ACTION_SCALE
    split_seed: int = 42
    split_fractions: tuple[float, float, float] = (0.9, 0.05, 0.05)
    proprio: bool = False                       # append the proprioception to the state
    route: bool = False                         # ... then the route cue (twin sessions only)
    keep_failed: bool = True                    # also failed demonstrations (see index_episodes)
    frame_cache: bool = True                    # frames from the per-resolution cache (else decoded per sample)
    counterfactual: bool = False                # also each labelled frame under the other mode (see above)
    counterfactual_steps: int = 8               # chunk steps a counterfactual sample trains (the runtime's execute_steps)


@dataclass(frozen=True)
class EpisodeRef:
    file: Path
    episode: int
    start: int                  # first row in the file's steps/
    length: int

    @property
    def key(self) -> str:
        return episode_key(self.file, self.episode)


def episode_key(file: str | Path, episode: int) -> str:
    """An episode's name in a folder, and the key the split draws on: file stem / episode name."""
    return f"{Path(file).stem}/{episode_name(episode)}"


def find_sessions(folder: str | Path) -> list[Path]:
    folder = Path(folder)
    if folder.is_file():
        return [folder]
    if not folder.is_dir():
        raise SessionError(f"session folder {folder} does not exist")
    files = sorted(folder.rglob("*.h5"))
    if not files:
        raise SessionError(f"no session files (*.h5) in {folder}")
    return files


def index_episodes(files: list[Path], keep_failed: bool = True) -> list[EpisodeRef]:
    """Every episode of the files; without `keep_failed`, not the demonstrations that
    failed (their end record says so): a demonstrator stuck at a fold for a minute is not
    worth imitating. Labelled episodes (DAgger) stay whatever their outcome: where the
    policy failed is where its labels teach most."""
    refs = []
    for f in files:
        with SessionReader(f) as r:
            if not r.has_frames:
                raise SessionError(f"{f} was recorded without frames; training needs them")
            labelled = r.has_labels
            failed = {ev["episode_index"] for ev in r.events()
                      if ev["kind"] == "episode_end" and ev["data"].get("success") is False}
            for e in range(r.num_episodes):
                if e in failed and not (keep_failed or labelled):
                    continue
                a, b = r.episode_bounds(e)
                refs.append(EpisodeRef(f, e, a, b - a))
    return refs


def split_episodes(refs: list[EpisodeRef], cfg: LoaderConfig = LoaderConfig()) -> dict[str, list[EpisodeRef]]:
    names = split_names([r.key for r in refs], cfg.split_seed, cfg.split_fractions)
    by_key = {r.key: r for r in refs}
    return {s: [by_key[k] for k in names[s]] for s in SPLITS}


def chunk_targets(actions_norm: np.ndarray, instructions: np.ndarray, t: int, horizon: int):
    """[H, 3] targets from step t on (zero-padded) and the [H] mask of the valid ones."""
    n = len(actions_norm)
    idx = np.arange(t, t + horizon)
    inside = idx < n
    target = np.zeros((horizon, 3), dtype=np.float32)
    target[inside] = actions_norm[idx[inside]]
    mask = inside.copy()
    mask[inside] &= instructions[idx[inside]] == instructions[t]
    target[~mask] = 0.0
    return target, mask


class SessionDataset(Dataset):
    """Samples of one split. Per-step arrays are loaded once; frames are read on demand,
    each DataLoader worker opening its own file handles."""

    def __init__(self, sessions: str | Path | list[Path], split: str = "train", config: LoaderConfig = LoaderConfig()):
        if split not in SPLITS + ("all",):
            raise SessionError(f"split must be one of {SPLITS + ('all',)}, got {split!r}")
        self.cfg = config
        files = sessions if isinstance(sessions, list) else find_sessions(sessions)
        refs = index_episodes(files, config.keep_failed)
        self.episodes = refs if split == "all" else split_episodes(refs, config)[split]
        scale = np.asarray(config.action_scale, dtype=np.float64)
        self._actions, self._prev, self._instr, self._proprio, self._route, self._counter = [], [], [], [], [], []
        others = []                         # (entry, label under the other mode, the other instruction)
        readers: dict[Path, SessionReader] = {}     # each file opened once, closed before any fork
        paths: dict = {}                            # (phantom, target) -> planned route, for `route`
        try:
            for ref in self.episodes:
                if ref.file not in readers:
                    readers[ref.file] = SessionReader(ref.file)
                reader = readers[ref.file]
                ep = reader.episode(ref.episode)
                target = ep.steps["label"] if "label" in ep.steps else ep.steps["action"]
                self._actions.append(np.clip(target / scale, -1.0, 1.0).astype(np.float32))
                self._prev.append(np.clip(ep.steps["prev_action"] / scale, -1.0, 1.0).astype(np.float32))
                self._instr.append(ep.steps["instruction"])
                if config.proprio:
                    self._proprio.append(_episode_proprio(reader, ep))
                if config.route:
                    self._route.append(_episode_route(reader, ep, paths))
                self._counter.append(False)
                if config.counterfactual and "label_other" in ep.steps:
                    others.append((len(self._counter) - 1, ep.steps["label_other"], other_instructions(ep.steps)))
        finally:
            for r in readers.values():
                r.close()
        for e, label_other, instr in others:        # entries after all actual ones, same frames and state
            self.episodes.append(self.episodes[e])
            self._actions.append(np.clip(label_other / scale, -1.0, 1.0).astype(np.float32))
            self._prev.append(self._prev[e])
            self._instr.append(instr)
            if config.proprio:
                self._proprio.append(self._proprio[e])
            if config.route:
                self._route.append(self._route[e])
            self._counter.append(True)
        lengths = np.array([r.length for r in self.episodes], dtype=np.int64)
        self._offsets = np.concatenate([[0], np.cumsum(lengths)])
        self._readers: dict[Path, SessionReader] = {}

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def locate(self, i: int) -> tuple[int, int]:
        """Sample index -> (episode number in this split, step in the episode)."""
        if not 0 <= i < len(self):
            raise IndexError(i)
        e = int(np.searchsorted(self._offsets, i, side="right") - 1)
        return e, i - int(self._offsets[e])

    def __getitem__(self, i: int) -> dict:
        e, t = self.locate(i)
        ref = self.episodes[e]
        frame = self._frame(ref, t)
        target, mask = chunk_targets(self._actions[e], self._instr[e], t, self.cfg.horizon)
        if self._counter[e]:
            mask[self.cfg.counterfactual_steps:] = False
            target[~mask] = 0.0
        state = np.concatenate([self._prev[e][t]] + ([self._proprio[e][t]] if self.cfg.proprio else [])
                               + ([self._route[e][t]] if self.cfg.route else []))
        return {"image": torch.from_numpy(np.ascontiguousarray(frame.transpose(2, 0, 1))),   # [3, S, S] uint8
                "instruction": str(self._instr[e][t]),
                "state": torch.from_numpy(state),          # [3] normalized (+ [6] proprioception, + [3] route)
                "actions": torch.from_numpy(target),                                     # [H, 3] normalized
                "action_mask": torch.from_numpy(mask),                                   # [H] bool
                "episode": ref.key, "frame_index": t}

    def _frame(self, ref: EpisodeRef, t: int) -> np.ndarray:
        size = self.cfg.image_size
        if size is not None and self.cfg.frame_cache:
            frames = self._readers.get(("cache", ref.file))
            if frames is None:
                frames = self._readers[("cache", ref.file)] = cached_frames(ref.file, size)
            return np.asarray(frames[ref.start + t])
        reader = self._readers.get(ref.file)
        if reader is None:
            reader = self._readers[ref.file] = SessionReader(ref.file)
        frame = reader.frame(ref.start + t)
        return frame if size is None else policy_frame(frame, size)

    def warm_cache(self) -> None:
        """Build the frame cache of every file now (with a progress bar), not in the
        middle of the first epoch."""
        if self.cfg.image_size is not None and self.cfg.frame_cache:
            for f in sorted({r.file for r in self.episodes}):
                cached_frames(f, self.cfg.image_size)

    def valid_pairs(self) -> int:
        """Frame-chunk-step pairs left after the horizon mask (the paper's count)."""
        total = 0
        for a, ins, counter in zip(self._actions, self._instr, self._counter):
            for t in range(len(a)):
                mask = chunk_targets(a, ins, t, self.cfg.horizon)[1]
                total += int(mask[: self.cfg.counterfactual_steps].sum() if counter else mask.sum())
        return total

    def instruction_counts(self) -> dict[str, int]:
        """Frames per instruction (the paper's instruction-composition table)."""
        names, counts = np.unique(np.concatenate(self._instr) if self._instr else np.array([]), return_counts=True)
        return {str(n): int(c) for n, c in zip(names, counts)}

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_readers"] = {}          # h5py handles and memory maps do not cross processes
        return d


def sample_at(dataset: Dataset, i: int, step: int) -> dict:
    """Sample `i` as drawn at optimizer step `step`: views that draw per visit
    (conditioning, mirror) have `sample(i, step)`; any other dataset is indexed."""
    return dataset.sample(i, step) if hasattr(dataset, "sample") else dataset[i]


class StepView(Dataset):
    """A view of `base` that draws per visit: `sample(i, step)` is sample `i` as shown at
    optimizer step `step` (a function of both, so a resumed run sees the same draws);
    indexing shows the step-0 draw."""

    def __init__(self, base: Dataset):
        self.base = base

    def __len__(self):
        return len(self.base)

    def __getitem__(self, i):
        return self.sample(i, 0)

    def sample(self, i: int, step: int) -> dict:
        raise NotImplementedError


def other_instructions(steps: dict) -> np.ndarray:
    """Per step the instruction of the other axial mode: urgent retraction for an advancing
    step, for a retracting one the episode's own forward form (canonical where it has none)."""
    forward = next((i for i, m in zip(steps["instruction"], steps["mode"]) if m == "advance"), FORWARD_NAVIGATION)
    return np.where(steps["mode"] == "advance", URGENT_RETRACTION, forward)


def _episode_proprio(reader: SessionReader, ep) -> np.ndarray:
    """[L, 6] proprioception at each step's frame: after the step before it, and for the
    first the episode's start, where the scope rests as commanded (achieved = motors)."""
    st = ep.steps
    calib = reader.attrs["calibration"]
    m0 = np.asarray(ep.initial_state[-4:], dtype=np.float64)     # the state vector ends with M1..M4
    depth = np.concatenate([[-m0[0] * calib["mm_per_unit"]], st["depth"][:-1]])
    bend = np.concatenate([[[m0[3] * calib["deg_per_unit"], m0[2] * calib["deg_per_unit"]]], st["bend"][:-1]])
    motors = np.concatenate([m0[None], st["motors"][:-1]])
    return proprio_vector(depth, bend, motors)


def _episode_route(reader: SessionReader, ep, paths: dict) -> np.ndarray:
    """[L, 3] route cue at each step's frame: from the tip pose after the step before it
    (the first from the start position, with the first step's orientation: the start
    pose's is not recorded, and one step turns the tip by at most 2 degrees)."""
    from twin.errors import TwinError
    from twin.phantoms.registry import build_phantom
    from twin.route import route_cue

    ph = reader.attrs.get("phantom")
    if reader.attrs.get("origin") != "twin" or not isinstance(ph, dict):
        raise SessionError(f"{reader.path}: the route cue needs a twin session (a real session has no planned route)")
    key = (json.dumps(ph, sort_keys=True), ep.target)
    if key not in paths:
        try:
            paths[key] = build_phantom(ph["name"], int(ph.get("seed", 0)), ph.get("params") or None).path_to(ep.target)
        except (TwinError, KeyError, IndexError) as e:
            raise SessionError(f"{reader.path}: cannot rebuild its phantom for the route cue ({e})") from None
    st = ep.steps
    pos = ep.rest_positions()[:-1]        # where the runtime sees the tip: in the still lumen
    quat = np.concatenate([st["tip_quat"][:1], st["tip_quat"][:-1]])
    return route_cue(paths[key], pos, quat)
