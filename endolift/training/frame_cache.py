"""Training frames at the policy's resolution, decoded once.

A session stores 480x480 frames, each a Blosc chunk; decoding and area-resizing one
costs far more than the 64 px sample the policy sees, and a training run reads every
frame many times. The first use of a session at a resolution writes all its frames,
resized, into one `.npy` file beside the phantom cache (keyed by the session's path,
size and modification time, so an edited or replaced file is decoded again); training
then memory-maps it."""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import Callable

import numpy as np
from tqdm import tqdm

from teleop.sessions.reader import SessionReader
from twin.policy_frame import policy_frame


def cache_dir() -> Path:
    root = Path(os.environ.get("ENDOLIFT_TWIN_CACHE", Path.home() / ".cache" / "endolift-twin"))
    return root / "frames"


def source_key(source: Path, size: int | None) -> str:
    """The cache key of a file's frames at `size` px: its path, size and modification time."""
    st = source.stat()
    ident = f"{source.resolve()}|{st.st_size}|{st.st_mtime_ns}|{size}"
    return hashlib.sha1(ident.encode()).hexdigest()[:16]


def build_cache(path: Path, shape: tuple[int, ...], fill: Callable[[np.ndarray], None]) -> None:
    """Write the uint8 array `shape` to `path` through `fill(memmap)`, atomically: a killed
    build leaves no half cache behind."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}.npy")
    out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=shape)
    fill(out)
    out.flush()
    del out
    os.replace(tmp, path)


def cached_frames(session: str | Path, size: int, progress: bool = True) -> np.ndarray:
    """[N, size, size, 3] uint8, memory-mapped: every frame of the session at `size` px."""
    session = Path(session)
    path = cache_dir() / f"{session.stem}-{source_key(session, size)}.npy"
    if not path.exists():
        with SessionReader(session) as r:
            def fill(out):
                for i in tqdm(range(len(out)), desc=f"frame cache {session.name} at {size} px", unit="frame",
                              disable=not progress, leave=False, mininterval=1.0):
                    out[i] = policy_frame(r.frame(i), size)

            build_cache(path, (r.num_steps, size, size, 3), fill)
    return np.load(path, mmap_mode="r")
