"""Counterfactual labels for sessions recorded without them: replay each episode exactly
in a twin built like the one that recorded it, and label every state with the
demonstrator's action under the *other* axial mode (`steps/label_other`). The trainer's
`--counterfactual` then pairs each frame with both instructions. DAgger rounds record
these labels as they go; this is for demonstrations and older rounds.

The file gains one dataset and nothing else changes; a replay that drifts from the
recording is refused before anything is written (its labels would be of other states)."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from teleop.errors import SessionError
from teleop.sessions.reader import SessionReader
from teleop.sessions.replay import replay_episode, twin_for
from twin.demonstrator import DemonstratorConfig, demonstrator_label
from twin.tasks import Mode

LABEL_VERSION = "1.2"           # the session format that declares steps/label_other


def counterfactual_labels(path: str | Path, demonstrator: DemonstratorConfig | None = None) -> np.ndarray:
    """[N, 3] the demonstrator's action under the other mode at each step's state."""
    with SessionReader(path) as r:
        labels = np.zeros((r.num_steps, 3))
        twin = twin_for(r, render=False)
        try:
            for e in range(r.num_episodes):
                ep = r.episode(e)
                modes = [Mode(m).other for m in ep.steps["mode"]]

                def label(i, obs):
                    labels[ep.start + i] = demonstrator_label(twin, obs, modes[i], demonstrator)

                drift = replay_episode(twin, r, ep, 0.0, 0.0, frames=False, before_step=label).first_drift
                if drift is not None:
                    raise SessionError(f"{path}: episode {e} does not replay exactly ({drift.quantity} "
                                       f"{drift.value:.3g} {drift.unit} off at step {drift.step}); not labelled")
        finally:
            twin.close()
    return labels


def relabel_file(path: str | Path, demonstrator: DemonstratorConfig | None = None) -> dict:
    """Add steps/label_other to one session (a session that has it is left as it is)."""
    with SessionReader(path) as r:
        if r.has_counterfactual_labels:
            return {"file": str(path), "steps": 0, "labelled": False}
    labels = counterfactual_labels(path, demonstrator)
    with h5py.File(path, "a") as f:
        f.create_dataset("steps/label_other", data=labels, chunks=True, maxshape=(None, 3))
        if tuple(map(int, str(f.attrs["format_version"]).split("."))) < (1, 2):
            f.attrs["format_version"] = LABEL_VERSION
    return {"file": str(path), "steps": len(labels), "labelled": True}


def _relabel(args) -> dict:
    return relabel_file(*args)


def relabel_sessions(files: list[Path], demonstrator: DemonstratorConfig | None = None, workers: int = 2,
                     progress: bool = True) -> list[dict]:
    """Label every session of `files` that lacks counterfactual labels; one file per task."""
    jobs = [(str(f), demonstrator) for f in files]
    bar = dict(total=len(jobs), desc="counterfactual labels", unit="session", disable=not progress)
    if workers <= 1 or len(jobs) <= 1:
        return [_relabel(j) for j in tqdm(jobs, **bar)]
    with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        return list(tqdm(pool.imap_unordered(_relabel, jobs), **bar))
