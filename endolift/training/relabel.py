"""Counterfactual labels for sessions recorded without them: replay each episode exactly
in a twin built like the one that recorded it, and label every state with the
demonstrator's action under the *other* axial mode (`steps/label_other`). The trainer's
`--counterfactual` then pairs each frame with both instructions. DAgger rounds record
these labels as they go; this is for demonstrations and older rounds.

The file gains one dataset and nothing else changes; a replay that drifts from the
recording is refused before anything is written (its labels would be of other states).

`retraction_labels` re-labels a session's retraction for a changed demonstrator (its
urgent retraction): every state's label under the retract mode, actual
(`steps/label`) or counterfactual (`steps/label_other`), becomes the given
demonstrator's; the advance labels stay (a demonstration's `steps/label` starts as its
recorded actions), the recorded actions stay as they are, and the file notes the
demonstrator that gave the labels (`retraction_labels_by`)."""

from __future__ import annotations

import json
import multiprocessing as mp
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np
from tqdm import tqdm

from teleop.errors import SessionError
from teleop.sessions.reader import SessionReader
from teleop.sessions.replay import replay_episode, twin_for
from twin.demonstrator import DemonstratorConfig, demonstrator_label
from twin.mode import Mode

LABEL_VERSION = "1.2"           # the session format that declares steps/label_other


def _labels_under(path: str | Path, demonstrator: DemonstratorConfig | None, mode_of) -> np.ndarray:
    """[N, 3] the demonstrator's action at each step's state under `mode_of(recorded mode)`."""
    with SessionReader(path) as r:
        labels = np.zeros((r.num_steps, 3))
        twin = twin_for(r, render=False)
        try:
            for e in range(r.num_episodes):
                ep = r.episode(e)
                modes = [mode_of(Mode(m)) for m in ep.steps["mode"]]

                def label(i, obs):
                    labels[ep.start + i] = demonstrator_label(twin, obs, modes[i], demonstrator)

                drift = replay_episode(twin, r, ep, 0.0, 0.0, frames=False, before_step=label).first_drift
                if drift is not None:
                    raise SessionError(f"{path}: episode {e} does not replay exactly ({drift.quantity} "
                                       f"{drift.value:.3g} {drift.unit} off at step {drift.step}); not labelled")
        finally:
            twin.close()
    return labels


def counterfactual_labels(path: str | Path, demonstrator: DemonstratorConfig | None = None) -> np.ndarray:
    """[N, 3] the demonstrator's action under the other mode at each step's state."""
    return _labels_under(path, demonstrator, lambda m: m.other)


def retraction_labels(path: str | Path, demonstrator: DemonstratorConfig | None = None) -> dict:
    """Make every retraction label of one counterfactually labelled session `demonstrator`'s
    (see the module docstring); a session already labelled by it is left as it is."""
    demonstrator = demonstrator or DemonstratorConfig()
    with SessionReader(path) as r:
        if not r.has_counterfactual_labels:
            raise SessionError(f"{path}: no counterfactual labels yet (run `endolift-twin relabel` without "
                               f"--retraction first)")
        if r.attrs.get("retraction_labels_by") == asdict(demonstrator):
            return {"file": str(path), "steps": 0, "labelled": False}
        retracting = np.array([Mode(m) == Mode.RETRACT for m in r.column("mode")])
        label = r.column("label") if r.has_labels else r.column("action")
        other = r.column("label_other")
    new = _labels_under(path, demonstrator, lambda m: Mode.RETRACT)
    label[retracting] = new[retracting]
    other[~retracting] = new[~retracting]
    with h5py.File(path, "a") as f:
        if "steps/label" in f:
            f["steps/label"][: len(label)] = label
        else:
            f.create_dataset("steps/label", data=label, chunks=True, maxshape=(None, 3))
        f["steps/label_other"][: len(other)] = other
        f.attrs["retraction_labels_by"] = json.dumps(asdict(demonstrator), sort_keys=True)
    return {"file": str(path), "steps": len(label), "labelled": True}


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
    path, demonstrator, retraction = args
    return (retraction_labels if retraction else relabel_file)(path, demonstrator)


def relabel_sessions(files: list[Path], demonstrator: DemonstratorConfig | None = None, workers: int = 2,
                     progress: bool = True, retraction: bool = False) -> list[dict]:
    """Label every session of `files` that lacks counterfactual labels (with `retraction`:
    re-label their retraction, `retraction_labels`); one file per task."""
    jobs = [(str(f), demonstrator, retraction) for f in files]
    bar = dict(total=len(jobs), desc="retraction labels" if retraction else "counterfactual labels",
               unit="session", disable=not progress)
    if workers <= 1 or len(jobs) <= 1:
        return [_relabel(j) for j in tqdm(jobs, **bar)]
    with mp.get_context("spawn").Pool(min(workers, len(jobs))) as pool:
        return list(tqdm(pool.imap_unordered(_relabel, jobs), **bar))
