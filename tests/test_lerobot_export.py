"""Sessions out as a LeRobotDataset v3 folder, read back as LeRobot's readers read it
(pyarrow for the parquet files, PyAV for the video) against the HDF5 it came from: every
scalar equal, every frame within the AV1 codec's error, the instruction switch per frame."""

import json
from pathlib import Path
import subprocess
import sys

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from sessions import TRIGGERED, plan, record_short
from teleop.errors import SessionError
from teleop.sessions.lerobot import CAMERA, export_lerobot
from teleop.sessions.reader import SessionReader


@pytest.fixture(scope="module")
def exported(colon_twin, tmp_path_factory):
    root = tmp_path_factory.mktemp("lerobot")
    record_short(colon_twin, root / "a.h5", [plan(0, 1), plan(1, 2, TRIGGERED, trigger_fraction=0.02)], max_steps=25)
    record_short(colon_twin, root / "b.h5", [plan(2, 3)], max_steps=15)
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "export", str(root / "a.h5"), str(root / "b.h5"),
                        "--format", "lerobot", "--out", str(root / "ds"), "--json", "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return root, json.loads(r.stdout)


def _sessions(root):
    out = []
    for name in ("a.h5", "b.h5"):
        with SessionReader(root / name) as r:
            out += [(r.episode(e), [r.frame(i) for i in range(*r.episode_bounds(e))]) for e in range(r.num_episodes)]
    return out


def test_info_and_tasks_say_what_the_dataset_holds(exported):
    root, short = exported
    info = json.loads((root / "ds" / "meta" / "info.json").read_text())
    assert short == {"out": str(root / "ds"), "format": "lerobot v3.0", "episodes": 3, "frames": 65, "tasks": 2,
                     "fps": 20.0}
    assert info["codebase_version"] == "v3.0" and info["fps"] == 20.0 and info["total_frames"] == 65
    f = info["features"]
    assert f[CAMERA]["dtype"] == "video" and f[CAMERA]["shape"] == [480, 480, 3]
    assert f["action"] == {"dtype": "float32", "shape": [3], "names": ["a_fwd", "a_ud", "a_lr"]}
    assert {"timestamp", "frame_index", "episode_index", "index", "task_index"} <= set(f)
    tasks = pq.read_table(root / "ds" / "meta" / "tasks.parquet")
    assert tasks.to_pydict() == {"task_index": [0, 1], "task": ["normal navigation", "urgent retraction"]}
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]   # pandas' index: the task


def test_every_scalar_reads_back_equal_and_the_switch_stays_per_frame(exported):
    root, _ = exported
    data = pq.read_table(root / "ds" / "data" / "chunk-000" / "file-000.parquet").to_pydict()
    episodes = pq.read_table(root / "ds" / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    tasks = ["normal navigation", "urgent retraction"]
    for k, (ep, _) in enumerate(_sessions(root)):
        e = episodes[k]
        rows = slice(e["dataset_from_index"], e["dataset_to_index"])
        st = ep.steps
        assert e["length"] == ep.length and data["episode_index"][rows] == [k] * ep.length
        assert np.array_equal(data["action"][rows], st["action"].astype(np.float32))
        assert np.array_equal(data["observation.tip_pose"][rows],
                              np.column_stack([st["tip_pos"], st["tip_quat"]]).astype(np.float32))
        assert np.array_equal(np.array(data["observation.state"][rows])[:, 0], st["depth"].astype(np.float32))
        assert np.array_equal(np.array(data["observation.contact_force"][rows])[:, 0],
                              st["contact_force"].astype(np.float32))
        assert [tasks[i] for i in data["task_index"][rows]] == list(st["instruction"])
        assert np.allclose(data["timestamp"][rows], st["frame_index"] / 20.0)
        assert data["human_takeover"][rows] == list(st["human_takeover"])
        modes = np.array(data["observation.mode"][rows])
        assert np.array_equal(modes == 1, st["mode"] == "retract")
        assert e["tasks"] == list(dict.fromkeys(st["instruction"]))
    assert episodes[1]["tasks"] == tasks                       # the triggered episode holds both
    assert data["index"] == list(range(65))


def test_every_frame_is_within_the_codecs_error(exported):
    root, _ = exported
    video = av.open(str(root / "ds" / "videos" / CAMERA / "chunk-000" / "file-000.mp4"))
    decoded = [f.to_ndarray(format="rgb24") for f in video.decode(video=0)]
    frames = [f for _, fs in _sessions(root) for f in fs]
    assert len(decoded) == len(frames) == 65
    err = np.array([np.abs(a.astype(int) - b).mean() for a, b in zip(decoded, frames)])
    psnr = np.array([10 * np.log10(255 ** 2 / np.mean((a.astype(float) - b) ** 2)) for a, b in zip(decoded, frames)])
    assert err.max() < 4.0 and psnr.min() > 33.0, (err.max(), psnr.min())     # AV1 at crf 30: about 2.3 levels
    episodes = pq.read_table(root / "ds" / "meta" / "episodes" / "chunk-000" / "file-000.parquet").to_pylist()
    assert [e[f"videos/{CAMERA}/from_timestamp"] for e in episodes] == [0.0, 1.25, 2.5]
    stats = json.loads((root / "ds" / "meta" / "stats.json").read_text())
    mean = np.mean([f.reshape(-1, 3).mean(0) for f in frames], axis=0) / 255
    assert np.allclose(np.array(stats[CAMERA]["mean"]).ravel(), mean, atol=1e-6)


def test_a_folder_is_never_written_over(exported, tmp_path):
    root, _ = exported
    with pytest.raises(SessionError, match="is not empty; refusing to write a dataset over it"):
        export_lerobot([root / "a.h5"], root / "ds", progress=False)


@pytest.fixture
def own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))


def test_a_lerobot_folder_gives_the_samples_its_sessions_give(exported, own_cache):
    from endolift.training.data import LoaderConfig, SessionDataset
    from endolift.training.lerobot_data import LeRobotFolderDataset

    root, _ = exported
    cfg = LoaderConfig(horizon=8, image_size=64)
    for split in ("all", "train"):
        h5 = SessionDataset([root / "a.h5", root / "b.h5"], split, cfg)
        lr = LeRobotFolderDataset(root / "ds", split, cfg)
        assert len(h5) == len(lr) > 0 and [r.key for r in h5.episodes] == lr.keys_of
    for i in range(len(h5)):
        a, b = h5[i], lr[i]
        assert (a["instruction"], a["episode"], a["frame_index"]) == (b["instruction"], b["episode"], b["frame_index"])
        assert torch.allclose(a["state"], b["state"], atol=1e-6) and torch.equal(a["action_mask"], b["action_mask"])
        assert torch.allclose(a["actions"], b["actions"], atol=1e-6)            # float32 in the parquet file
        assert (a["image"].float() - b["image"].float()).abs().mean() < 3.0     # the codec's error, resized


def test_endolift_trains_from_a_lerobot_folder(exported, own_cache, tmp_path):
    from endolift.policy.config import preset
    from endolift.training.trainer import TrainConfig, train

    root, _ = exported
    out = tmp_path / "run"
    train(preset("dummy"), TrainConfig(data=str(root / "ds"), out=str(out), steps=3, batch_size=4, warmup_steps=1,
                                       val_every=3, ckpt_every=3, loader_workers=0, val_batches=1), progress=False)
    assert (out / "policy" / "model.pt").exists()
    with pytest.raises(SessionError, match="proprioception and the route cue come from twin sessions only"):
        from endolift.training.data import LoaderConfig
        from endolift.training.lerobot_data import LeRobotFolderDataset

        LeRobotFolderDataset(root / "ds", "train", LoaderConfig(proprio=True))


BY_LEROBOT = Path(__file__).parent / "data" / "lerobot_v30_by_lerobot"    # written by LeRobot 0.4.4 itself


def test_a_dataset_lerobot_wrote_gives_samples_here(own_cache):
    """Another platform's dataset (its own camera key and robot type, a 48x64 video, an
    instruction switch in episode 1 at frame 12), as LeRobot's writer laid it out."""
    from endolift.training.data import LoaderConfig
    from endolift.training.lerobot_data import LeRobotFolderDataset, LeRobotKeys

    keys = LeRobotKeys(camera="observation.images.endoscope", action="action", prev_action=None)
    ds = LeRobotFolderDataset(BY_LEROBOT, "all", LoaderConfig(horizon=8, image_size=32), keys)
    assert len(ds) == 74 and ds.keys_of == ["episode_000000", "episode_000001", "episode_000002"]
    before, at = ds[24 + 11], ds[24 + 12]
    assert (before["instruction"], at["instruction"]) == ("forward navigation", "urgent retraction")
    assert ds[24 + 8]["action_mask"].tolist() == [True] * 4 + [False] * 4     # the chunk ends at the switch
    assert before["actions"][0, 0].item() == pytest.approx(-0.5) and at["actions"][0, 0].item() == pytest.approx(0.5)
    assert ds[24]["state"].tolist() == [0.0, 0.0, 0.0]                          # no previous action at a start
    assert tuple(at["image"].shape) == (3, 32, 32) and at["image"].float().std() > 10   # a lumen, not a blank
    with pytest.raises(SessionError, match="has no feature 'observation.images.tip'"):
        LeRobotFolderDataset(BY_LEROBOT, "all", LoaderConfig(image_size=32))


def test_endolift_trains_from_the_dataset_lerobot_wrote_by_the_cli(tmp_path):
    env = {**__import__("os").environ, "ENDOLIFT_TWIN_CACHE": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "train", "--data", str(BY_LEROBOT), "--out",
                        str(tmp_path / "run"), "--preset", "dummy", "--steps", "2", "--batch-size", "4",
                        "--val-every", "2", "--ckpt-every", "2", "--loader-workers", "0", "--quiet",
                        "--lerobot-camera", "observation.images.endoscope", "--lerobot-prev-action", ""],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "run" / "policy" / "model.pt").exists()
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "train", "--data", str(BY_LEROBOT), "--out",
                        str(tmp_path / "run2"), "--preset", "dummy", "--steps", "2"], capture_output=True, text=True,
                       env=env)
    assert r.returncode == 2 and "has no feature 'observation.images.tip'" in r.stderr
