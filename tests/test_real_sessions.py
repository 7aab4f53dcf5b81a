"""Real-robot sessions against the twin: sessions built in the twin with known
distortions (150 ms command latency, 10 % axial scale error, timestamp jitter, dropped
frames, truncation, the MP4 + CSV layout; a lab's 640x480 capture of a circular endoscope
image at 30 fps with a spreadsheet's CSV), imported, compared and calibrated."""

import csv as csv_mod
import json
import re
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest

from endolift.cli import main
from teleop.real.calibrate import calibrate
from teleop.real.compare import compare
from teleop.real.drive import Drive, Similarity, features, lumen_center, pair_scores, replay, small_grey, timing
from teleop.real.search import SearchConfig, estimate, first_motion_tick, latency_on_whole
from teleop.errors import SessionError
from teleop.real.mp4_csv import export_mp4_csv, import_mp4_csv
from teleop.real.real_like import Distortion, LabCamera, make_real_like
from teleop.real.session import read_real, write_real
from twin.calibration import ENV
from twin.config import COMPARE_RENDER, RenderMode, TwinConfig
from twin.errors import UnknownPhantomError
from twin.sim import Twin

SEARCH = SearchConfig(max_latency_ms=250.0, scales=(0.9, 0.95, 1.0, 1.05, 1.1, 1.15, 1.2), frame_stride=3)
TRUE = Distortion(latency_ms=150.0, axial_scale=1.1, jitter_ms=5.0, drop_rate=0.1, seed=4)


@pytest.fixture(scope="module")
def distorted(tmp_path_factory):
    s = make_real_like("colon", 60, TRUE)
    path = write_real(tmp_path_factory.mktemp("real") / "colon_real.h5", s)
    return s, path


def frame_scores(s, twin_frames):
    """SSIM and lumen centre error of RGB twin frames (real row -> frame) against the session's."""
    sim = Similarity(s.fov_mask)
    scores = np.array([pair_scores(sim, features(s.frames[r], s.fov_mask), features(f, s.fov_mask))
                       for r, f in sorted(twin_frames.items())])
    return scores[:, 0], scores[:, 1]


def test_round_trip_and_what_the_log_holds(distorted):
    s, path = distorted
    r = read_real(path)
    assert r.phantom == "colon" and r.notes == [] and r.frames.shape[1:] == (480, 480, 3)
    assert np.array_equal(r.motors, s.motors) and np.array_equal(r.camera_t, s.camera_t)
    t = timing(r)
    assert t["commands"] == 60 and t["frames"] == len(s.camera_t) < 61          # some frames were dropped
    assert t["dropped_frames"] == 61 - len(s.camera_t)
    assert 3.0 < t["command_jitter_ms"] < 12.0                                   # 5 ms sd on each stamp


def test_compare_recovers_latency_and_scale(distorted, tmp_path):
    s, _ = distorted
    rep = compare(s, tmp_path, search=SEARCH, video=True, progress=False)
    assert abs(rep["estimated_latency_ms"] - 150.0) <= 50.0
    assert abs(rep["axial_scale"] - 1.1) <= 0.05 * 1.1
    assert rep["frames_compared"] == len(s.camera_t)
    est = rep["search"]                 # the one replay is the fitted drive's, the given drive scored on the window
    assert rep["drive"] == {"latency_ms": est["latency_ms_window"], "axial_scale": est["axial_scale"],
                            "bend_scale": est["bend_scale"]}
    assert rep["ssim_mean"] > est["score_ssim_nominal"] and est["score_ssim"] > est["score_ssim_nominal"]
    assert list(rep["wall_s"]) == ["search", "replay", "scores_and_video", "whole_session", "plot"]
    for key in ("video", "plot", "html"):
        assert (tmp_path / rep[key].split("/")[-1]).stat().st_size > 500
    assert json.loads((tmp_path / "compare.json").read_text())["axial_scale"] == rep["axial_scale"]


@pytest.mark.slow
@pytest.mark.parametrize("latency_ms,axial,bend", [(0.0, 0.9, 1.1), (300.0, 1.1, 0.9), (150.0, 1.025, 0.95)])
def test_the_shipped_search_recovers_latency_within_a_step_and_scales_within_0025(latency_ms, axial, bend):
    # 160-step sessions (`bench search` times 240), the search as compare and calibrate run it
    s = make_real_like("colon", 160, Distortion(latency_ms=latency_ms, axial_scale=axial, bend_scale=bend,
                                                jitter_ms=5.0, drop_rate=0.05, seed=int(latency_ms)))
    est = estimate("colon", COMPARE_RENDER.applied(TwinConfig()), s)
    assert abs(est["latency_ms"] - latency_ms) <= 50.0
    assert abs(est["axial_scale"] - axial) <= 0.025 and abs(est["bend_scale"] - bend) <= 0.025
    assert est["replays"] <= 50


def test_the_search_reads_only_its_window_after_the_first_motion(distorted):
    """A long session costs its window: frames past it turned to noise change nothing; an
    operator's still start moves the window along."""
    s, _ = distorted
    cfg = SearchConfig(max_latency_ms=250.0, scales=(1.0, 1.1), window_steps=40, frame_stride=3)
    k_of_frame = np.round(s.camera_t * s.control_hz).astype(int) - 1
    noisy = s.frames.copy()
    late = k_of_frame >= 40
    noisy[late] = np.random.default_rng(0).integers(0, 256, noisy[late].shape, dtype=np.uint8)
    a, b = estimate("colon", TwinConfig(), s, cfg), estimate("colon", TwinConfig(), replace(s, frames=noisy), cfg)
    assert a == b and a["window_steps"] == 40 and late.sum() > 10
    held = s.motors.copy()
    held[:20] = held[0]                                    # the robot told to stay put for 20 commands
    assert first_motion_tick(replace(s, motors=held)) == int(np.floor(s.command_t[19] * s.control_hz))
    assert first_motion_tick(s) == 0


def test_compare_checks_the_latency_on_the_whole_session(distorted):
    """A replay of the whole session at 100 ms, two steps short of the robot's 150, scored
    shifted: the whole-session check finds 150 with no replay of its own."""
    s, _ = distorted
    with Twin("colon") as twin:
        frames = replay(twin, s, Drive(100.0, 1.1, 1.0))["frames"]
    check = latency_on_whole(s, {r: small_grey(s.frames[r]) for r in frames},
                             {r: small_grey(f) for r, f in frames.items()}, 100.0, row_stride=1)
    assert check["latency_ms"] == 150.0
    assert sorted(check["ssim_by_latency_ms"]) == [0.0, 50.0, 100.0, 150.0, 200.0]


def test_a_pipelined_replay_pairs_each_frame_with_the_step_it_shows(distorted):
    """A replay on a pipelined twin (`--pipelined`): the same motion and the same frames as
    synchronous gl, each paired with the step it shows (the last one too)."""
    s, _ = distorted
    reps = []
    for late in (0, 1):
        with Twin("colon", RenderMode(frame_latency_steps=late, renderer="gl").applied(TwinConfig())) as twin:
            reps.append(replay(twin, s, Drive(150.0, 1.1, 1.0)))
    a, b = reps
    assert np.array_equal(a["depth_mm"], b["depth_mm"]) and np.array_equal(a["bend_deg"], b["bend_deg"])
    assert sorted(a["frames"]) == sorted(b["frames"]) == list(range(len(s.camera_t)))
    assert all(np.array_equal(a["frames"][r], b["frames"][r]) for r in a["frames"])


def test_the_compare_report_in_a_real_browser(distorted, tmp_path, capsys):
    """compare --screenshot: headless Chromium loads compare.html with its plot, as a
    person opens it; the PNG shows the table's text and the plot's curves."""
    import cv2

    _, path = distorted
    assert main(["compare", str(path), "--out", str(tmp_path), "--no-search", "--no-video", "--screenshot",
                 "--json", "--quiet"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    shot = cv2.imread(rep["screenshot"])
    assert shot.shape == (1400, 1000, 3)
    white = (shot > 245).all(axis=2).mean()
    assert 0.5 < white < 0.97                                   # a page: mostly background, something drawn
    blue = np.abs(shot.astype(int) - (180, 119, 31)).max(axis=2) < 30     # matplotlib's tab:blue, BGR
    orange = np.abs(shot.astype(int) - (14, 127, 255)).max(axis=2) < 30   # tab:orange
    assert blue.sum() > 300 and orange.sum() > 300              # the plot loaded beside the page: both curves


def test_a_faithful_session_matches_the_twin_exactly():
    s = make_real_like("colon", 25, Distortion())
    with Twin("colon") as twin:
        rep = replay(twin, s, Drive())
    ssim, lumen = frame_scores(s, rep["frames"])
    assert ssim.min() > 0.999 and lumen.max() < 1e-6


@pytest.mark.slow
def test_calibration_brings_the_disagreement_down(distorted, tmp_path, monkeypatch):
    s, path = distorted
    calib = calibrate([path], None, tmp_path / "calib.json", SEARCH, progress=False)
    assert abs(calib["latency_ms"] - 150.0) <= 50.0
    assert calib["mm_per_unit"] == pytest.approx(0.05 * 1.1, rel=0.05)
    fit = calib["fitted_on"][0]                 # both over the search window
    assert fit["ssim_after"] > fit["ssim_before"] + 0.1
    monkeypatch.setenv(ENV, str(tmp_path / "calib.json"))
    with Twin("colon") as twin:                                     # every twin now uses the calibration
        assert twin.cfg.scope.mm_per_unit == pytest.approx(calib["mm_per_unit"])
        after = frame_scores(s, replay(twin, s, Drive(latency_ms=calib["latency_ms"]))["frames"])
    monkeypatch.delenv(ENV)
    with Twin("colon") as twin:
        before = frame_scores(s, replay(twin, s, Drive())["frames"])
    assert after[0].mean() > before[0].mean() + 0.1
    assert np.median(after[1]) < np.median(before[1])


def test_mp4_and_csv_import(distorted, tmp_path):
    s, _ = distorted
    mp4, csv = export_mp4_csv(s, tmp_path / "tip.mp4", tmp_path / "loop.csv")
    r = import_mp4_csv(mp4, csv, phantom="colon", start_depth_mm=s.start_depth_mm, start_bend_deg=s.start_bend_deg)
    assert r.notes == [] and len(r.camera_t) == len(s.camera_t) and len(r.command_t) == 60
    assert np.allclose(r.motors, s.motors, atol=1e-5) and np.allclose(r.camera_t, s.camera_t, atol=1e-5)
    assert np.abs(r.frames.astype(int) - s.frames.astype(int)).mean() < 6          # MP4 is lossy, not wrong
    # a CSV cut mid-line imports the rows before it, and says so
    text = csv.read_text().splitlines()
    cut = tmp_path / "cut.csv"
    cut.write_text("\n".join(text[:31]) + "\n" + text[31][:12] + "\n")
    r = import_mp4_csv(mp4, cut, phantom="colon")
    assert len(r.command_t) <= 30 and len(r.camera_t) <= 30 and "row 32" in r.notes[0]
    # an MP4 shorter than its CSV: up to the last frame, with a note
    short = tmp_path / "short.mp4"
    export_mp4_csv(read_real_like_prefix(s, 20), short, tmp_path / "unused.csv")
    r = import_mp4_csv(short, csv, phantom="colon")
    assert len(r.camera_t) == 20 and "ends after 20" in r.notes[0]


def read_real_like_prefix(s, n):
    return replace(s, camera_t=s.camera_t[:n], frames=s.frames[:n])


@pytest.mark.slow
def test_a_lab_recording_from_a_640x480_30fps_camera_imports_and_compares(tmp_path):
    lab = Distortion(latency_ms=200.0, axial_scale=1.1, jitter_ms=3.0, drop_rate=0.05, seed=7, camera_fps=30.0)
    s = make_real_like("colon", 60, lab)
    s = replace(s, instruction=np.array(["急停, urgent retraction" if k >= 40 else "forward navigation"
                                         for k in range(60)]))
    mp4, table = export_mp4_csv(s, tmp_path / "lab.mp4", tmp_path / "export.csv", frame_of=LabCamera())
    assert cv2_size(mp4) == (640, 480)
    # the lab's spreadsheet: its own column order, a column outside the schema, CRLF, quoting
    rows = list(csv_mod.reader(table.open(newline="", encoding="utf-8")))
    order = [rows[0].index(c) for c in ("M4", "M3", "instruction", "M2", "M1", "command_time_s", "frame_time_s",
                                        "source", "human_takeover")]
    lab_csv = tmp_path / "lab.csv"
    with lab_csv.open("w", newline="", encoding="utf-8") as fh:
        w = csv_mod.writer(fh)
        for k, row in enumerate(rows):
            w.writerow([row[i] for i in order] + (["force_N"] if k == 0 else [f"{0.01 * k:.2f}"]))
    raw = lab_csv.read_bytes()
    assert raw.count(b"\r\n") == len(rows) and '"急停, urgent retraction"'.encode() in raw
    assert sum(1 for r in rows[1:] if r[0] and not r[1]) > 15          # frame rows of their own: 30 fps on 20 Hz

    r = import_mp4_csv(mp4, lab_csv, phantom="colon", start_depth_mm=s.start_depth_mm, start_bend_deg=s.start_bend_deg)
    assert r.frames.shape == (len(s.camera_t), 480, 480, 3) and len(r.command_t) == 60
    assert np.allclose(r.motors, s.motors, atol=1e-5) and r.instruction[45] == "急停, urgent retraction"
    assert r.fov_mask.shape == (480, 480) and abs(r.fov_mask.mean() - np.pi / 4) < 0.03    # the circle
    note = next(n for n in r.notes if "lab.mp4: frames 640x480 -> 480x480: the square x " in n)
    x0, x1, y0, y1 = map(int, re.search(r"x (\d+)\.\.(\d+), y (\d+)\.\.(\d+) around the endoscope's field of view, "
                                        r"outside the endoscope's image masked \(2\d % of the view\)$", note).groups())
    assert np.allclose([x0, x1, y0, y1], [90, 550, 10, 470], atol=3)     # the 460 px circle, found to MP4's blur
    assert any("column(s) force_N are not in the session schema: kept aside under extra/" in n for n in r.notes)
    inside = r.fov_mask
    assert np.abs(r.frames[:, inside].astype(int) - s.frames[:, inside].astype(int)).mean() < 8   # lossy, not wrong
    path = write_real(tmp_path / "lab.h5", r)
    with h5py.File(path, "r") as f:                    # what import stored satisfies the schema, mask and all
        assert f["camera/rgb"].shape[1:] == (480, 480, 3) and f["camera/fov_mask"].shape == (480, 480)
        assert json.loads(f.attrs["camera_transform"]) == {"source_wh": [640, 480], "crop": [x0, y0, x1 - x0]}
        assert f["extra/force_N"].shape == (len(rows) - 1,)
    back = read_real(path)
    assert np.array_equal(back.fov_mask, r.fov_mask)

    rep = compare(back, tmp_path / "cmp", search=SEARCH, video=False, progress=False)
    assert abs(rep["estimated_latency_ms"] - 200.0) <= 50.0
    assert abs(rep["axial_scale"] - 1.1) <= 0.025
    # inside the endoscope's image only: the fitted twin looks like the lab's video, the twin's own drive does not
    assert rep["ssim_mean"] > 0.9 > rep["search"]["score_ssim_nominal"]
    assert rep["lumen_center_error_px"] < 5                 # and the black corners are taken for no lumen


def cv2_size(mp4):
    import cv2
    cap = cv2.VideoCapture(str(mp4))
    size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    cap.release()
    return size


def test_bad_files_are_one_line_errors(distorted, tmp_path, capsys):
    s, path = distorted
    twin_session = next(p for p in __import__("pathlib").Path("recordings").glob("colon_seed1_part0.h5"))
    with pytest.raises(SessionError, match="is not a real-robot session"):
        read_real(twin_session)
    (tmp_path / "junk.h5").write_bytes(b"junk")
    with pytest.raises(SessionError, match="HDF5 cannot open it"):
        read_real(tmp_path / "junk.h5")
    v2 = tmp_path / "v2.h5"
    v2.write_bytes(path.read_bytes())
    with h5py.File(v2, "a") as f:
        f.attrs["format_version"] = "2.0"
    with pytest.raises(SessionError, match="schema version 2.0 is not supported"):
        read_real(v2)
    apart = tmp_path / "apart.h5"
    write_real(apart, read_real_like_prefix(s, len(s.camera_t)).__class__(**{**s.__dict__, "command_t": s.command_t + 100}))
    with pytest.raises(SessionError, match="streams cannot be aligned"):
        read_real(apart)
    with pytest.raises(SessionError, match="refusing to overwrite"):
        write_real(path, s)
    wide = replace(s, frames=np.zeros((len(s.camera_t), 480, 640, 3), np.uint8))
    with pytest.raises(SessionError, match=r"^camera/rgb has shape \(\d+, 480, 640, 3\), the real-session schema needs "
                                           r"\(\d+, 480, 480, 3\) \(import maps other frame sizes to the 480x480 view\)$"):
        write_real(tmp_path / "wide.h5", wide)
    assert not (tmp_path / "wide.h5").exists()
    rc = main(["compare", str(tmp_path / "junk.h5"), "--out", str(tmp_path / "o")])
    assert rc == 2 and capsys.readouterr().err.strip().count("\n") == 0
    bad = tmp_path / "calib.json"
    bad.write_text(json.dumps({"format": "endolift-twin-calibration", "mm_per_unit": -1, "deg_per_unit": 0.02,
                               "latency_ms": 0}))
    rc = main(["--calibration", str(bad), "snapshot", "--out", str(tmp_path / "x.png")])
    assert rc == 2 and "mm_per_unit must be a positive number" in capsys.readouterr().err


def test_a_truncated_session_imports_up_to_where_it_breaks(distorted, tmp_path):
    s, path = distorted
    cut = tmp_path / "cut.h5"
    cut.write_bytes(path.read_bytes())
    with h5py.File(cut, "a") as f:           # the recorder died: frames stop at 30, timestamps went on
        rgb = f["camera/rgb"][:30]
        del f["camera/rgb"]
        f["camera/rgb"] = rgb
        m = f["commands/motors"][:40]
        del f["commands/motors"]
        f["commands/motors"] = m
    r = read_real(cut)
    assert len(r.camera_t) == 30 and len(r.command_t) == 40 and len(r.notes) == 2
    assert "imported up to there" in r.notes[0]


def test_frames_read_from_the_file_as_they_are_indexed(distorted, tmp_path):
    import pickle

    _, path = distorted
    mem, lazy = read_real(path), read_real(path, frames_in_memory=False)
    n = len(mem.frames)
    assert lazy.frames.shape == mem.frames.shape and len(lazy.frames) == n
    assert np.array_equal(lazy.frames[3], mem.frames[3]) and np.array_equal(lazy.frames[-1], mem.frames[-1])
    assert np.array_equal(lazy.frames[2:9:3], mem.frames[2:9:3]) and lazy.frames[:0].shape == (0, 480, 480, 3)
    assert np.array_equal(np.asarray(lazy.frames), mem.frames)
    assert np.array_equal(pickle.loads(pickle.dumps(lazy.frames))[5], mem.frames[5])
    with pytest.raises(IndexError):
        lazy.frames[n]
    # compare scores and draws the file's frames as it would the same frames in memory
    a = compare(mem, tmp_path / "a", search=None, video=True, progress=False)
    b = compare(lazy, tmp_path / "b", search=None, video=True, progress=False)
    assert (a["ssim_mean"], a["lumen_center_error_px"]) == (b["ssim_mean"], b["lumen_center_error_px"])
    assert cv2_size(a["video"]) == cv2_size(b["video"]) == (960, 540)
    assert np.array_equal(video_frames(a["video"]), video_frames(b["video"]))


def test_compare_stops_with_the_error_when_its_replay_or_its_pass_fails(distorted, tmp_path):
    """The replay and the pass over the real frames run in two processes: either one failing
    ends compare with its error, the other one not left waiting."""
    import shutil

    s, path = distorted
    with pytest.raises(UnknownPhantomError, match="no_such_phantom"):  # the replay's twin cannot be built
        compare(s, tmp_path / "a", phantom="no_such_phantom", search=None, progress=False)
    gone = shutil.copy(path, tmp_path / "gone.h5")
    lazy = read_real(gone, frames_in_memory=False)
    Path(gone).unlink()                                              # the pass cannot read the frames
    with pytest.raises(SessionError, match="gone.h5: camera/rgb frame 0 cannot be read"):
        compare(lazy, tmp_path / "b", search=None, progress=False)


def video_frames(mp4) -> np.ndarray:
    import cv2
    cap, frames = cv2.VideoCapture(str(mp4)), []
    while (got := cap.read())[0]:
        frames.append(got[1])
    cap.release()
    return np.array(frames)


def test_compare_cli_on_a_folder_and_its_json(distorted, tmp_path, capsys):
    _, path = distorted
    folder = tmp_path / "sessions"
    folder.mkdir()
    (folder / "a_real.h5").write_bytes(path.read_bytes())
    assert main(["compare", str(folder / "a_real.h5"), "--out", str(tmp_path / "one"), "--no-search", "--no-video",
                 "--json", "--quiet"]) == 0
    rep = json.loads(capsys.readouterr().out)
    for key in ("frames_compared", "estimated_latency_ms", "axial_scale", "lumen_center_error_px"):
        assert key in rep
    assert main(["compare", str(folder), "--out", str(tmp_path / "all"), "--no-search", "--no-video", "--json",
                 "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)["sessions"]
    assert [row["session"] for row in summary] == ["a_real.h5"] and (tmp_path / "all" / "summary.json").is_file()


def test_lumen_centre_finds_the_dark_region():
    img = np.full((480, 480, 3), 200, np.uint8)
    img[300:360, 60:120] = 5
    assert np.allclose(lumen_center(img), [90, 330], atol=12)


def test_replay_plugin_and_command_hold_real_sessions_to_their_floor(pytester, capsys):
    src = __import__("pathlib").Path(__file__).resolve().parents[1] / "recordings" / "colon_real_latency150_scale110.h5"
    suite = pytester.mkdir("sessions")
    (suite / "ok_real.h5").write_bytes(src.read_bytes())
    (suite / "strict_real.h5").write_bytes(src.read_bytes())
    with h5py.File(suite / "strict_real.h5", "a") as f:
        f.attrs["regression_ssim_min"] = 0.9999          # more than the twin reproduces through MP4 compression
    pytester.makeini("[pytest]\nreplay_sessions = sessions\n")
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=1, failed=1)
    result.stdout.fnmatch_lines(["*strict_real.h5: the twin's mean SSIM against the real frames is 0.99*, below its floor 1.000*"])
    # `replay` replays what the plugin replays, with the same verdict
    from endolift.cli import main
    capsys.readouterr()
    assert main(["replay", str(suite / "ok_real.h5"), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["real"] and d["ok"] and d["frames"] == 21 and 0.972 <= d["ssim_mean"] < d["ssim_floor"] + 0.03
    assert main(["replay", str(suite / "strict_real.h5")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: the twin's mean SSIM against the real frames is 0.99") and err.endswith("below its floor 1.000")
