"""Training samples from a LeRobotDataset v3 folder (local; nothing is downloaded): a
dataset recorded on another platform, or twin sessions exported with `export --format
lerobot`, trains EndoLIFT as a folder of sessions does. `LeRobotKeys` maps the folder's
keys to the policy's inputs: the camera, the action (motor units, scaled by the loader's
`action_scale`), the previous action (or the episode's previous row), and the task as the
instruction. The samples are `SessionDataset`'s: the same split (by the source session and
episode an export records, else by episode index), chunk targets and horizon mask.

The frames are decoded once per resolution into a memory-mapped cache beside the sessions'
(`frame_cache.cache_dir`). Proprioception and the route cue are the twin's own inputs and
are not read from a LeRobot folder."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset
from tqdm import tqdm

from endolift.training.data import LoaderConfig, chunk_targets, episode_key
from endolift.training.frame_cache import build_cache, cache_dir, source_key
from teleop.errors import SessionError
from teleop.sessions.schema import episode_name
from teleop.sessions.splits import SPLITS, split_names
from twin.policy_frame import policy_frame


@dataclass(frozen=True)
class LeRobotKeys:
    """Which of the folder's features are the policy's inputs."""

    camera: str = "observation.images.tip"
    action: str = "action"                          # [3] a_fwd, a_ud, a_lr in motor units
    prev_action: str | None = "observation.prev_action"   # None: the episode's previous action (0 first)


def is_lerobot_folder(path: str | Path) -> bool:
    return (Path(path) / "meta" / "info.json").is_file()


class LeRobotFolderDataset(Dataset):
    """Samples of one split of a LeRobotDataset v3 folder, as `SessionDataset` gives them."""

    def __init__(self, root: str | Path, split: str = "train", config: LoaderConfig = LoaderConfig(),
                 keys: LeRobotKeys = LeRobotKeys()):
        import pyarrow.parquet as pq

        if split not in SPLITS + ("all",):
            raise SessionError(f"split must be one of {SPLITS + ('all',)}, got {split!r}")
        if config.proprio or config.route:
            raise SessionError(f"{root}: a LeRobot folder gives frames, instructions and actions; proprioception "
                               f"and the route cue come from twin sessions only")
        self.root, self.cfg, self.keys = Path(root), config, keys
        if not is_lerobot_folder(self.root):
            raise SessionError(f"{self.root} is not a LeRobotDataset folder (no meta/info.json)")
        self.info = json.loads((self.root / "meta" / "info.json").read_text())
        if not str(self.info.get("codebase_version", "")).startswith("v3"):
            raise SessionError(f"{self.root}: LeRobot codebase {self.info.get('codebase_version')!r}; v3.0 is read")
        feats = self.info["features"]
        for key in (keys.camera, keys.action) + ((keys.prev_action,) if keys.prev_action else ()):
            if key not in feats:
                raise SessionError(f"{self.root} has no feature {key!r} (it has: {', '.join(sorted(feats))})")
        if feats[keys.camera]["dtype"] != "video":
            raise SessionError(f"{self.root}: {keys.camera!r} is {feats[keys.camera]['dtype']}, not a video")
        tasks = pq.read_table(self.root / "meta" / "tasks.parquet")
        names = tasks.column("task").to_pylist() if "task" in tasks.column_names else \
            tasks.column("__index_level_0__").to_pylist()
        task_of = dict(zip(tasks.column("task_index").to_pylist(), names))
        episodes = sorted((row for f in sorted((self.root / "meta" / "episodes").glob("*/*.parquet"))
                           for row in pq.read_table(f).to_pylist()), key=lambda e: e["episode_index"])
        columns = [keys.action, "task_index", "episode_index"] + ([keys.prev_action] if keys.prev_action else [])
        data = [pq.read_table(f, columns=columns) for f in sorted((self.root / "data").glob("*/*.parquet"))]
        rows = {c: np.concatenate([np.asarray(t.column(c).to_pylist()) for t in data]) for c in columns}
        scale = np.asarray(config.action_scale, dtype=np.float64)
        cam, fps = f"videos/{keys.camera}", float(self.info["fps"])
        # each episode's video file, (file index, chunk index), and its first frame there
        video = [((e[f"{cam}/file_index"], e[f"{cam}/chunk_index"]), int(round(e[f"{cam}/from_timestamp"] * fps)))
                 for e in episodes]
        self._video_frames: dict = {}             # frames per video file, for the decode
        for (where, _), e in zip(video, episodes):
            self._video_frames[where] = self._video_frames.get(where, 0) + e["length"]
        keys_of = [episode_key(e["source_file"], e["source_episode"]) if "source_file" in e
                   else episode_name(e["episode_index"]) for e in episodes]
        where = {k: e for e, k in enumerate(keys_of)}
        chosen = range(len(episodes)) if split == "all" else \
            [where[k] for k in split_names(keys_of, config.split_seed, config.split_fractions)[split]]
        self._actions, self._prev, self._instr, self._video, self.keys_of = [], [], [], [], []
        for e in chosen:
            ep = episodes[e]
            a, b = ep["dataset_from_index"], ep["dataset_to_index"]
            action = rows[keys.action][a:b].astype(np.float64)
            prev = rows[keys.prev_action][a:b] if keys.prev_action else np.vstack([np.zeros((1, 3)), action[:-1]])
            self._actions.append(np.clip(action / scale, -1.0, 1.0).astype(np.float32))
            self._prev.append(np.clip(prev / scale, -1.0, 1.0).astype(np.float32))
            self._instr.append(np.array([task_of[int(i)] for i in rows["task_index"][a:b]]))
            self._video.append(video[e])
            self.keys_of.append(keys_of[e])
        lengths = np.array([len(a) for a in self._actions], dtype=np.int64)
        self._offsets = np.concatenate([[0], np.cumsum(lengths)])
        self._frames = None

    def __len__(self) -> int:
        return int(self._offsets[-1])

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(i)
        e = int(np.searchsorted(self._offsets, i, side="right") - 1)
        t = i - int(self._offsets[e])
        frame = self._frame(e, t)
        target, mask = chunk_targets(self._actions[e], self._instr[e], t, self.cfg.horizon)
        return {"image": torch.from_numpy(np.ascontiguousarray(frame.transpose(2, 0, 1))),
                "instruction": str(self._instr[e][t]), "state": torch.from_numpy(self._prev[e][t].copy()),
                "actions": torch.from_numpy(target), "action_mask": torch.from_numpy(mask),
                "episode": self.keys_of[e], "frame_index": t}

    def _frame(self, e: int, t: int) -> np.ndarray:
        if self._frames is None:
            self._frames = self.frames()
        where, start = self._video[e]
        return np.asarray(self._frames[where][start + t])

    def frames(self, progress: bool = True) -> dict:
        """Every video file of the camera at the policy's resolution, memory-mapped
        ((file index, chunk index) -> [N, S, S, 3] uint8), decoded once per size."""
        import av

        size = self.cfg.image_size
        out = {}
        for where, n in self._video_frames.items():
            video = self.root / self.info["video_path"].format(video_key=self.keys.camera, chunk_index=where[1],
                                                               file_index=where[0])
            path = cache_dir() / f"lerobot-{source_key(video, size)}.npy"
            if not path.exists():
                h, w = self.info["features"][self.keys.camera]["shape"][:2]

                def fill(cache, video=video, n=n):
                    k = 0
                    with av.open(str(video)) as c:
                        for f in tqdm(c.decode(video=0), total=n, desc=f"decode {video.name}", unit="frame",
                                      disable=not progress, leave=False):
                            if k == n:
                                break
                            rgb = f.to_ndarray(format="rgb24")
                            cache[k] = rgb if size is None else policy_frame(rgb, size)
                            k += 1
                    if k < n:
                        raise SessionError(f"{video} holds {k} frames; its episodes list {n}")

                build_cache(path, (n, h, w, 3) if size is None else (n, size, size, 3), fill)
            out[where] = np.load(path, mmap_mode="r")
        return out

    def warm_cache(self) -> None:
        self._frames = self.frames()

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_frames"] = None          # memory maps do not cross processes
        return d
