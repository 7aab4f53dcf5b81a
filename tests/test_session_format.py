"""The HDF5 session format: what the writer puts in, the reader gets back, old files
stay readable, and the schema page documents every entry."""

import re
from pathlib import Path

import h5py
import numpy as np
import pytest

from sessions import TRIGGERED, plan, record_short
from teleop.sessions import schema
from teleop.errors import SessionError
from teleop.sessions.reader import SessionReader
from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter, StepRow

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def session(colon_twin, tmp_path_factory):
    path = tmp_path_factory.mktemp("fmt") / "s.h5"
    out = record_short(colon_twin, path, [plan(0, 3, TRIGGERED, trigger_fraction=0.02,
                                               instruction="failed recovery navigation"), plan(1, 4)], max_steps=24)
    return path, out


def test_every_step_and_field_round_trips(session, colon_twin):
    path, out = session
    with SessionReader(path) as r:
        assert r.complete and r.has_frames
        assert r.num_episodes == 2 and r.num_steps == sum(o["steps"] for o in out)
        a = r.attrs
        assert a["format"] == schema.FORMAT_NAME and a["format_version"] == schema.FORMAT_VERSION
        assert a["phantom"]["name"] == "colon" and a["control_hz"] == 20.0
        assert a["calibration"]["action_scale"] == [60.0, 150.0, 150.0]
        assert a["env_args"]["env_kwargs"]["phantom"]["name"] == "colon"
        assert len(a["state_names"]) == len(colon_twin.get_state())
        ep = r.episode(0)
        s = ep.steps
        n = ep.length
        assert np.array_equal(s["frame_index"], np.arange(n)) and np.array_equal(s["index"], np.arange(n))
        assert np.allclose(s["timestamp"], np.arange(n) / 20.0)
        assert np.all(np.diff(s["wall_time"]) >= 0)
        assert np.allclose(s["action_norm"], s["action"] / np.array([60.0, 150.0, 150.0]))
        # previous action = what was executed one step before; zero at the start
        assert np.array_equal(s["prev_action"][0], np.zeros(3))
        assert np.array_equal(s["prev_action"][1:], s["executed_action"][:-1])
        assert np.all(s["action"][:, 0][s["mode"] == "advance"][:3] < 0)        # advancing: a_fwd < 0
        assert set(s["source"]) == {"expert"} and not s["human_takeover"].any()
        assert np.array_equal(s["motors"][:, 1], -s["motors"][:, 0])              # M2 = -M1
        assert np.allclose(np.linalg.norm(s["tip_quat"], axis=1), 1.0)
        assert ep.initial_state.shape == (len(a["state_names"]),) and ep.seed == 3
        frame = r.frame(ep.start)
        assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8 and frame.std() > 5
        # the trigger episode switches instruction and mode at one step
        assert s["instruction"][0] == "failed recovery navigation"
        switch = int(np.argmax(s["instruction"] == "urgent retraction"))
        assert switch > 0 and set(s["mode"][switch:]) == {"retract"} and set(s["mode"][:switch]) == {"advance"}
        kinds = [e["kind"] for e in r.events()]
        assert kinds.count("episode_start") == 2 and kinds.count("episode_end") == 2
        assert "monitor" in kinds and kinds.index("monitor") < len(kinds) - 1
        trig = next(e for e in r.events() if e["kind"] == "monitor")
        assert trig["step"] == switch and trig["episode_index"] == 0
        masks = r.masks()
        assert sorted(sum(masks.values(), [])) == ["episode_000000", "episode_000001"]


def test_datasets_carry_units_and_the_frame_is_one_chunk(session):
    with h5py.File(session[0], "r") as f:
        for e in schema.ALL:
            if e.optional and e.name not in f:      # steps/label: only in sessions recorded with labels
                continue
            assert f[e.name].attrs["unit"] == e.unit
        assert f["steps/rgb"].chunks == (1, 480, 480, 3) and "steps/label" not in f
        assert f["steps/action"].dtype == np.float64


def test_writer_validates_and_finalize_twice_is_safe(colon_twin, tmp_path):
    meta = SessionMeta.from_twin(colon_twin)
    path = tmp_path / "v.h5"
    w = SessionWriter.create(path, meta, RecorderConfig(frames=True))
    obs = colon_twin.reset(seed=1)
    with pytest.raises(SessionError, match="episodes begun"):
        w.append(StepRow.from_step(obs, obs, action=[0, 0, 0], state=colon_twin.get_state(), episode_index=0,
                                   instruction="normal navigation", mode="advance", source="teleop"))
    w.begin_episode(seed=1, options={}, kind="teleop", target=0, initial_state=colon_twin.get_state(),
                    initial_tip_pos=obs.tip_pos_m)
    small = StepRow.from_step(obs, obs, action=[0, 0, 0], state=colon_twin.get_state(), episode_index=0,
                              instruction="normal navigation", mode="advance", source="teleop")
    small.rgb = np.zeros((224, 224, 3), np.uint8)
    with pytest.raises(SessionError, match="480, 480, 3"):
        w.append(small)
    nan = StepRow.from_step(obs, obs, action=[np.nan, 0, 0], state=colon_twin.get_state(), episode_index=0,
                            instruction="normal navigation", mode="advance", source="teleop")
    with pytest.raises(SessionError, match="action is not finite"):
        w.append(nan)
    w.finalize()
    w.finalize()
    with pytest.raises(SessionError, match="finalized"):
        w.log("note", {})
    with pytest.raises(SessionError, match="refusing to overwrite"):
        SessionWriter.create(path, meta)
    with SessionReader(path) as r:
        assert r.complete and r.num_steps == 0
        with pytest.raises(SessionError, match="open for reading"):
            r.append(small)


def test_reader_refuses_a_newer_major_version_and_a_missing_dataset(session, tmp_path):
    import shutil

    newer = tmp_path / "newer.h5"
    shutil.copy(session[0], newer)
    with h5py.File(newer, "r+") as f:
        f.attrs["format_version"] = f"{schema.MAJOR + 1}.0"
    with pytest.raises(SessionError, match=f"format {schema.MAJOR + 1}.0; this version reads {schema.MAJOR}.x"):
        SessionReader(newer)
    broken = tmp_path / "broken.h5"
    shutil.copy(session[0], broken)
    with h5py.File(broken, "r+") as f:
        del f["steps/motors"]
    with pytest.raises(SessionError, match="lacks steps/motors"):
        SessionReader(broken)
    with pytest.raises(SessionError, match="not an endolift-twin session"):
        with h5py.File(tmp_path / "other.h5", "w") as f:
            f["x"] = 1
        SessionReader(tmp_path / "other.h5")


def test_committed_recordings_read_through_the_current_reader():
    from teleop.real.session import read_real

    everything = sorted((ROOT / "recordings").glob("*.h5"))
    assert sum(f.stat().st_size for f in everything) < 10e6
    real = [f for f in everything if "real" in f.name]
    files = [f for f in everything if f not in real]
    assert {f.name.split("_")[0] for f in files} == {"colon", "lung", "stomach"}
    assert real and all(read_real(f).notes == [] for f in real)
    for f in files:
        with SessionReader(f) as r:           # checks every entry of the schema
            assert r.complete and r.num_steps > 0 and r.num_episodes >= 1
            assert int(r.attrs["format_version"].split(".")[0]) == schema.MAJOR


def test_schema_page_documents_every_entry_and_attribute():
    page = (ROOT / "docs" / "session_format.md").read_text()
    assert f"version {schema.FORMAT_VERSION}" in page
    for e in schema.ALL:
        row = re.search(rf"^\| `{re.escape(e.name)}` \|(.+)$", page, re.M)
        assert row, f"{e.name} missing from docs/session_format.md"
        assert e.unit in row.group(1) and e.dtype in row.group(1)
    for key in schema.ATTRS:
        assert f"`{key}`" in page, key
    assert "mask/" in page


@pytest.mark.parametrize("name", schema.FRAME_COMPRESSIONS)
def test_every_frame_filter_the_schema_offers_writes_and_reads_back(name, tmp_path):
    from teleop.sessions.writer import COMPRESSORS

    assert tuple(COMPRESSORS) == schema.FRAME_COMPRESSIONS     # what `record --compression` offers
    frame = np.random.default_rng(1).integers(0, 255, schema.FRAME_SHAPE, dtype=np.uint8)
    with h5py.File(tmp_path / "f.h5", "w") as f:
        f.create_dataset("rgb", data=frame[None], chunks=(1, *schema.FRAME_SHAPE), **COMPRESSORS[name]())
    with h5py.File(tmp_path / "f.h5", "r") as f:
        assert np.array_equal(f["rgb"][0], frame)
