"""Twin sessions as a LeRobotDataset v3 folder, laid out as LeRobot's own writer lays it
out (codebase v3.0: `meta/info.json`, `meta/stats.json`, `meta/tasks.parquet`,
`meta/episodes/`, `data/chunk-000/file-000.parquet`, one AV1 MP4 per camera holding every
episode), so LeRobot, openpi and anything that reads LeRobot datasets read twin sessions.

Each step row is one frame: the tip-camera frame seen before the action, the commanded
action in motor units, the state after it. The instruction is the frame's task, so a
mid-episode switch to urgent retraction stays visible frame by frame (`task_index`), and
an episode lists every task it holds. Written with pyarrow and PyAV (no LeRobot needed)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np
from tqdm import tqdm

from teleop.errors import SessionError
from teleop.sessions.events import Source
from teleop.sessions.reader import SessionReader
from twin.mode import Mode

CODEBASE_VERSION = "v3.0"
CAMERA = "observation.images.tip"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
SOURCES = [s.value for s in Source]             # control_source: an index into these
MODES = [m.value for m in Mode]                 # mode: an index into these (advance, retract)


@dataclass(frozen=True)
class LeRobotExportConfig:
    """How the videos are encoded: LeRobot's own defaults (`encode_video_frames`)."""

    robot_type: str = "endolift_bidirectional_endoscope"
    vcodec: str = "libsvtav1"
    pix_fmt: str = "yuv420p"
    gop: int = 2                     # keyframe every 2 frames: random access for training
    crf: int = 30
    chunks_size: int = 1000          # files per chunk folder (LeRobot's default)


# the per-frame features beyond LeRobot's own indices: name -> (dtype, names, column of the session)
FEATURES = {
    "action": ("float32", ["a_fwd", "a_ud", "a_lr"], "action"),
    "action.executed": ("float32", ["a_fwd", "a_ud", "a_lr"], "executed_action"),
    "observation.prev_action": ("float32", ["a_fwd", "a_ud", "a_lr"], "prev_action"),
    "observation.state": ("float32", ["depth_mm", "bend_ud_deg", "bend_lr_deg", "m1", "m2", "m3", "m4"], None),
    "observation.tip_pose": ("float32", ["x_m", "y_m", "z_m", "qx", "qy", "qz", "qw"], None),
    "observation.contact_force": ("float32", ["contact_n", "tip_contact_n"], None),
    "observation.mode": ("int64", {"values": MODES}, None),
    "control_source": ("int64", {"values": SOURCES}, None),
    "human_takeover": ("bool", ["human_takeover"], "human_takeover"),
}


def _columns(st: dict) -> dict[str, np.ndarray]:
    """[L, k] per feature from one episode's step columns."""
    cols = {name: np.asarray(st[col], dtype=dtype).reshape(len(st["index"]), -1)
            for name, (dtype, _, col) in FEATURES.items() if col is not None}
    cols["observation.state"] = np.column_stack([st["depth"], st["bend"], st["motors"]]).astype(np.float32)
    cols["observation.tip_pose"] = np.column_stack([st["tip_pos"], st["tip_quat"]]).astype(np.float32)
    cols["observation.contact_force"] = np.column_stack([st["contact_force"], st["tip_contact_force"]]
                                                        ).astype(np.float32)
    cols["observation.mode"] = np.array([[MODES.index(m)] for m in st["mode"]], dtype=np.int64)
    cols["control_source"] = np.array([[SOURCES.index(s)] for s in st["source"]], dtype=np.int64)
    return cols


QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)      # LeRobot's DEFAULT_QUANTILES, keys q01 ... q99


def _stats(x: np.ndarray) -> dict:
    """LeRobot's per-feature statistics over the frame axis (compute_stats.py)."""
    x = np.asarray(x, dtype=np.float64)
    out = {"min": x.min(0).tolist(), "max": x.max(0).tolist(), "mean": x.mean(0).tolist(),
           "std": x.std(0).tolist(), "count": [len(x)]}
    return out | {f"q{int(q * 100):02d}": np.quantile(x, q, axis=0).tolist() for q in QUANTILES}


class _PixelStats:
    """Per-channel min, max, mean and std of the frames, in [0, 1], shaped [3, 1, 1] as
    LeRobot keeps image statistics."""

    def __init__(self):
        self.sum, self.sq, self.n, self.frames = np.zeros(3), np.zeros(3), 0, 0
        self.lo, self.hi = np.ones(3), np.zeros(3)
        self.sample: list[np.ndarray] = []       # every 97th pixel, for the quantiles

    def add(self, rgb: np.ndarray) -> None:
        x = rgb.reshape(-1, 3) / 255.0
        self.sum += x.sum(0)
        self.sq += (x ** 2).sum(0)
        self.lo, self.hi = np.minimum(self.lo, x.min(0)), np.maximum(self.hi, x.max(0))
        self.sample.append(x[::97])
        self.n += len(x)
        self.frames += 1

    def stats(self) -> dict:
        mean = self.sum / self.n
        std = np.sqrt(np.maximum(self.sq / self.n - mean ** 2, 0.0))
        chan = lambda v: [[[float(c)]] for c in v]
        sample = np.concatenate(self.sample)
        return {"min": chan(self.lo), "max": chan(self.hi), "mean": chan(mean), "std": chan(std),
                "count": [self.frames]} | {f"q{int(q * 100):02d}": chan(np.quantile(sample, q, axis=0))
                                           for q in QUANTILES}


class _Video:
    """One MP4 for every episode's frames, one after the other (LeRobot v3 keeps many
    episodes per video file and finds each by its from/to timestamps)."""

    def __init__(self, path: Path, fps: float, cfg: LeRobotExportConfig, size: tuple[int, int]):
        import os

        import av

        os.environ.setdefault("SVT_LOG", "1")          # SVT-AV1 prints its configuration otherwise
        path.parent.mkdir(parents=True, exist_ok=True)
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(cfg.vcodec, rate=Fraction(fps).limit_denominator(1000))
        self.stream.width, self.stream.height = size[1], size[0]
        self.stream.pix_fmt = cfg.pix_fmt
        self.stream.options = {"g": str(cfg.gop), "crf": str(cfg.crf)}
        self.frames = 0

    def add(self, rgb: np.ndarray) -> None:
        import av

        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
        frame.pts = self.frames
        for packet in self.stream.encode(frame):
            self.container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        for packet in self.stream.encode():
            self.container.mux(packet)
        self.container.close()


def export_lerobot(sessions: list[str | Path], out: str | Path, cfg: LeRobotExportConfig | None = None,
                   progress: bool = True) -> dict:
    """Write the episodes of `sessions` (twin session files, in order) to the
    LeRobotDataset v3 folder `out`; returns its info.json."""
    cfg = cfg or LeRobotExportConfig()
    out = Path(out)
    if out.exists() and any(out.iterdir()):
        raise SessionError(f"{out} is not empty; refusing to write a dataset over it (choose another --out)")
    if not sessions:
        raise SessionError("no session files to export")
    readers = [SessionReader(p) for p in sessions]
    try:
        fps = {float(r.attrs["control_hz"]) for r in readers}
        frames = {bool(r.has_frames) for r in readers}
        if len(fps) != 1:
            raise SessionError(f"the sessions were recorded at different rates ({sorted(fps)} Hz); export them apart")
        if len(frames) != 1:
            raise SessionError("some sessions have frames and some do not; export them apart")
        fps, with_video = fps.pop(), frames.pop()
        return _write(readers, out, cfg, fps, with_video, progress)
    finally:
        for r in readers:
            r.close()


def _write(readers, out: Path, cfg: LeRobotExportConfig, fps: float, with_video: bool, progress: bool) -> dict:
    import pyarrow as pa
    import pyarrow.parquet as pq

    tasks: dict[str, int] = {}
    data: dict[str, list] = {}
    episodes = []
    video, pixels = None, _PixelStats()
    total = 0
    bar = tqdm(total=sum(r.num_steps for r in readers), desc="export lerobot", unit="frame", disable=not progress)
    for r in readers:
        for e in range(r.num_episodes):
            ep = r.episode(e)
            st, n = ep.steps, ep.length
            task_idx = np.array([tasks.setdefault(str(t), len(tasks)) for t in st["instruction"]], dtype=np.int64)
            cols = _columns(st)
            cols["timestamp"] = (st["frame_index"] / fps).astype(np.float32)[:, None]
            cols["frame_index"] = st["frame_index"].astype(np.int64)[:, None]
            cols["episode_index"] = np.full((n, 1), len(episodes), dtype=np.int64)
            cols["index"] = np.arange(total, total + n, dtype=np.int64)[:, None]
            cols["task_index"] = task_idx[:, None]
            for k, v in cols.items():
                data.setdefault(k, []).append(v)
            row = {"episode_index": len(episodes), "tasks": list(dict.fromkeys(str(t) for t in st["instruction"])),
                   "length": n, "data/chunk_index": 0, "data/file_index": 0,
                   "dataset_from_index": total, "dataset_to_index": total + n,
                   "source_file": r.path.name, "source_episode": e}
            if with_video:
                if video is None:
                    first = r.frame(ep.start)
                    video = _Video(out / VIDEO_PATH.format(video_key=CAMERA, chunk_index=0, file_index=0), fps,
                                   cfg, first.shape[:2])
                    size = first.shape
                start_frame = video.frames
                for i in range(n):
                    rgb = r.frame(ep.start + i)
                    video.add(rgb)
                    pixels.add(rgb)
                    bar.update(1)
                row.update({f"videos/{CAMERA}/chunk_index": 0, f"videos/{CAMERA}/file_index": 0,
                            f"videos/{CAMERA}/from_timestamp": start_frame / fps,
                            f"videos/{CAMERA}/to_timestamp": video.frames / fps})
            else:
                bar.update(n)
            row.update({"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0})
            episodes.append(row)
            total += n
    bar.close()
    if video is not None:
        video.close()
    columns = {k: np.concatenate(v) for k, v in data.items()}
    features = _features(columns, with_video, size if with_video else None, fps, cfg)
    # data: one parquet file (array features as lists, scalars as columns)
    table = pa.table({k: (pa.array(v[:, 0]) if features[k]["shape"] == [1] else pa.array(list(v)))
                      for k, v in columns.items()})
    (out / "data" / "chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(table, out / DATA_PATH.format(chunk_index=0, file_index=0))
    # tasks: the instruction strings, the task as the index
    (out / "meta" / "episodes" / "chunk-000").mkdir(parents=True, exist_ok=True)
    pq.write_table(_tasks_table(tasks), out / "meta" / "tasks.parquet")
    pq.write_table(pa.Table.from_pylist(episodes), out / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    stats = {k: _stats(v) for k, v in columns.items()}
    if with_video:
        stats[CAMERA] = pixels.stats()
    info = {"codebase_version": CODEBASE_VERSION, "robot_type": cfg.robot_type, "total_episodes": len(episodes),
            "total_frames": total, "total_tasks": len(tasks), "chunks_size": cfg.chunks_size,
            "data_files_size_in_mb": 100, "video_files_size_in_mb": 200, "fps": fps,
            "splits": {"train": f"0:{len(episodes)}"}, "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if with_video else None, "features": features}
    (out / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (out / "meta" / "stats.json").write_text(json.dumps(stats, indent=4))
    return info


def _tasks_table(tasks: dict[str, int]):
    """LeRobot reads tasks.parquet with pandas, the task string as the index: the pandas
    metadata pyarrow writes from a DataFrame, written here without pandas."""
    import pyarrow as pa

    table = pa.table({"task_index": pa.array(list(tasks.values()), pa.int64()),
                      "task": pa.array(list(tasks), pa.string())})
    meta = {"index_columns": ["task"], "column_indexes": [], "pandas_version": "2.2.3", "creator": {},
            "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                         "numpy_type": "int64", "metadata": None},
                        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object",
                         "metadata": None}]}
    return table.replace_schema_metadata({b"pandas": json.dumps(meta).encode()})


def _features(columns: dict, with_video: bool, size, fps: float, cfg: LeRobotExportConfig) -> dict:
    feats = {}
    if with_video:
        h, w, c = size
        feats[CAMERA] = {"dtype": "video", "shape": [h, w, c], "names": ["height", "width", "channels"],
                         "info": {"video.height": h, "video.width": w, "video.codec": cfg.vcodec.replace("lib", "")
                                  .replace("svt", ""), "video.pix_fmt": cfg.pix_fmt, "video.is_depth_map": False,
                                  "video.fps": fps, "video.channels": c, "has_audio": False}}
    for name, (dtype, names, _) in FEATURES.items():
        feats[name] = {"dtype": dtype, "shape": [columns[name].shape[1]], "names": names}
    for name in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        feats[name] = {"dtype": "float32" if name == "timestamp" else "int64", "shape": [1], "names": None}
    return feats
