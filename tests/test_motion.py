"""The wall moves on its own (`twin.motion`): the lung breathes with its set amplitude and
period, contraction waves travel along the colon, the collision wall follows the drawn one,
and a moving twin restores and replays exactly."""

import dataclasses

import numpy as np
import pytest

from twin.config import MotionConfig, RenderMode, TissueConfig, TwinConfig
from twin.errors import TwinError
from twin.motion import WallMotion
from twin.phantoms import build_phantom
from twin.sim import Twin
from twin.quiet import pybullet as pb
from twin.tissue import LumenMesh

BREATHING = MotionConfig(kind="breathing")
PERIOD_S = 60.0 / BREATHING.breaths_per_min


def moving(kind: str, renderer: str = "gl") -> TwinConfig:
    return RenderMode(renderer=renderer, motion=kind).applied(TwinConfig())


@pytest.fixture(scope="module")
def lung_motion():
    ph = build_phantom("lung", 0)
    return ph, WallMotion(ph, LumenMesh(ph.mesh_path).vertices, BREATHING)


def test_the_lung_breathes_with_its_amplitude_and_period(lung_motion):
    ph, m = lung_motion
    assert np.abs(m.displacement(0.0)).max() == 0.0                      # end of expiration: the rest mesh
    full = m.displacement(PERIOD_S / 2)                                  # full inspiration
    along = full @ ph.entry_direction
    # the periphery moves by the set amplitude (plus its dilation), the trachea hardly
    assert along.max() == pytest.approx(BREATHING.breathing_amplitude_mm * 1e-3, rel=0.1)
    near_entry = np.linalg.norm(m.rest - ph.entry_point, axis=1) < 0.02
    assert np.abs(along[near_entry]).max() < 0.1 * along.max()
    np.testing.assert_allclose(m.displacement(PERIOD_S * 3 + 0.7), m.displacement(0.7), atol=1e-12)
    assert np.abs(m.displacement(PERIOD_S / 4)).max() < np.abs(full).max()


def test_contraction_waves_travel_along_the_colon():
    cfg = MotionConfig(kind="peristalsis")
    ph = build_phantom("colon", 0)
    m = WallMotion(ph, LumenMesh(ph.mesh_path).vertices, cfg)
    path = ph.path_to(0)
    s = np.array([path.project(p)[0] for p in m.rest[::20]])
    crest = []
    for t in (0.0, 2.0):
        squeeze = -np.einsum("ij,ij->i", m.displacement(t)[::20], m._radial[::20])   # inward motion
        band = (s > 0.1) & (s < 0.25)                     # one wavelength away from both ends
        crest.append(s[band][np.argmax(squeeze[band])])
    speed = cfg.wave_length_mm * 1e-3 * cfg.waves_per_min / 60.0
    assert crest[1] - crest[0] == pytest.approx(2.0 * speed, abs=2e-3)  # 8 mm in 2 s, along the path


def test_the_collision_wall_follows_the_drawn_one(lung_motion):
    _, m = lung_motion
    with Twin("lung", moving("breathing"), render=False) as tw:
        path = tw.paths[0]
        s = 0.8 * path.length
        c, t = path.point_at(s), path.tangent_at(s)
        side = np.cross(t, [0.0, 0.0, 1.0])
        side /= np.linalg.norm(side)
        hits = []
        for t_s in (0.0, PERIOD_S / 2):
            tw.reset(seed=0, options={"motion_t0_s": t_s})
            start = c + m.centre_motion(c, t_s)          # the lumen's centre there, moved
            hit = pb.rayTest(start.tolist(), (start + side * 0.05).tolist(), physicsClientId=tw.client)[0]
            assert hit[0] in tw.wall_bodies
            hits.append(np.array(hit[3]))
    moved_by = hits[1] - hits[0]
    # where the drawn wall at the rest hit point went
    k = np.argmin(np.linalg.norm(m.rest - hits[0], axis=1))
    drawn = m.displacement(PERIOD_S / 2)[k]
    assert np.linalg.norm(drawn) > 5e-3                                  # the periphery moved several mm ...
    assert np.linalg.norm(moved_by - drawn) < 1.5e-3                     # ... and its collision wall with it


def test_the_drawn_wall_moves_with_the_period():
    with Twin("lung", moving("breathing")) as tw:
        rest = tw.reset(seed=0, options={"motion_t0_s": 0.0}).rgb
        again = tw.reset(seed=0, options={"motion_t0_s": PERIOD_S}).rgb
        held = tw.reset(seed=0, options={"motion_t0_s": PERIOD_S / 2}).rgb
    assert np.array_equal(rest, again)
    assert np.abs(held.astype(float) - rest).mean() > 2.0


def test_a_restored_moving_twin_goes_on_as_before():
    with Twin("lung", moving("breathing")) as tw:
        tw.reset(seed=3)
        for _ in range(10):
            tw.step([-40.0, 0.0, 0.0])
        saved, frame = tw.snapshot(), tw.render_frame()
        ahead = [tw.step([-40.0, 20.0, 0.0]) for _ in range(30)]
        back = tw.restore(saved)
        again = [tw.step([-40.0, 20.0, 0.0]) for _ in range(30)]
    assert np.array_equal(back.rgb, frame)
    assert all(np.array_equal(a.tip_pos_m, b.tip_pos_m) and np.array_equal(a.rgb, b.rgb) for a, b in zip(ahead, again))
    assert not np.array_equal(ahead[0].rgb, ahead[-1].rgb)


def test_motion_needs_the_gl_renderer():
    with pytest.raises(TwinError, match="gl renderer"):
        Twin("lung", moving("breathing", renderer="pybullet"))


def test_a_still_wall_is_the_one_without_motion():
    """Motion off by default: no pieces, and a session from before has none."""
    assert TwinConfig().tissue.motion.kind == "none"
    old = dataclasses.asdict(TwinConfig())
    del old["tissue"]["motion"]
    assert TwinConfig.from_dict(old).tissue.motion == MotionConfig()
    assert TissueConfig().motion.on is False


@pytest.mark.slow
def test_a_session_recorded_with_motion_replays_exactly(tmp_path):
    import json
    import subprocess
    import sys

    out = tmp_path / "rec"
    cli = [sys.executable, "-m", "endolift.cli"]
    r = subprocess.run(cli + ["record", "--phantom", "lung", "--episodes", "1", "--max-steps", "120", "--workers",
                              "1", "--renderer", "gl", "--motion", "breathing", "--out", str(out), "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode in (0, 1), r.stderr          # 1: the 120-step demonstration fell short, and is kept
    (session,) = out.glob("lung_seed0_part*.h5")
    r = subprocess.run(cli + ["replay", str(session), "--frames", "--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    report = json.loads(r.stdout)
    assert report["ok"] and report["episodes"][0]["max_frame_dev"] == 0.0


def test_all_is_each_phantoms_own_motion(lung_motion):
    ph, _ = lung_motion
    lung = WallMotion(ph, ph.entry_point[None], MotionConfig(kind="all"))
    colon = build_phantom("colon", 0)
    gut = WallMotion(colon, colon.entry_point[None], MotionConfig(kind="all"))
    assert (lung.breathing, lung.peristalsis, gut.breathing, gut.peristalsis) == (True, False, False, True)


@pytest.mark.slow
def test_the_closed_loop_runs_with_the_wall_moving(tmp_path):
    """Two trial processes, each starting its twin's render process (the gl renderer)."""
    from endolift.evaluation.closed_loop import ClosedLoopConfig, run_closed_loop
    from endolift.policy import SHIPPED
    from teleop.sessions.reader import SessionReader
    from twin.protocol import EpisodeLimits

    cfg = ClosedLoopConfig(phantoms=("lung",), trials=1, workers=2, motion="breathing", yielding_wall=True,
                           limits=EpisodeLimits(nav_max_s=2.0, trigger_max_s=1.5, retract_max_s=4.0))
    rep = run_closed_loop(cfg, {"shipped": str(SHIPPED)}, tmp_path, progress=False)
    assert rep["config"]["motion"] == "breathing" and rep["config"]["yielding_wall"] and len(rep["trials"]) == 2
    with SessionReader(rep["trials"][0]["session"]) as r:
        tissue = r.attrs["twin_config"]["tissue"]
        assert tissue["motion"]["kind"] == "breathing" and tissue["visible_dent"]


def _drive(tw, steps: int, seed: int = 3):
    from twin.demonstrator import Demonstrator
    from twin.mode import Mode

    obs = tw.reset(seed=seed)
    demo = Demonstrator.for_twin(tw)
    out = [obs]
    for _ in range(steps):
        out.append(tw.step(demo.act(out[-1], Mode.ADVANCE), render=False))
    return out


def _hold(tw, steps: int):
    """The scope held still while the wall goes on moving."""
    for _ in range(steps):
        obs = tw.step([0.0, 0.0, 0.0], render=False)
    return obs


def test_a_moving_session_keeps_where_the_tip_is_in_the_still_lumen(tmp_path):
    """The route cue and the task checks see the tip in the still lumen; a session of a
    moving wall stores that position (read with plain h5py), one of a still wall does not."""
    import h5py

    from teleop.sessions.reader import SessionReader
    from teleop.sessions.writer import RecorderConfig, SessionMeta, SessionWriter, StepRow
    from twin.mode import Mode

    for kind in ("breathing", "none"):
        path = tmp_path / f"{kind}.h5"
        with Twin("lung", moving(kind)) as tw:
            obs = _drive(tw, 60)
            with SessionWriter.create(path, SessionMeta.from_twin(tw), RecorderConfig(frames=False)) as w:
                w.begin_episode(seed=3, options={}, kind="forward", target=tw.target, initial_state=tw.get_state(),
                                initial_tip_pos=obs[0].tip_pos_m, initial_tip_rest_pos=obs[0].tip_rest_m)
                for before, after in zip(obs, obs[1:]):
                    w.append(StepRow.from_step(before, after, action=after.action, state=tw.get_state(),
                                               episode_index=0, instruction="advance", mode=Mode.ADVANCE,
                                               source="expert"))
        with h5py.File(path, "r") as f:
            if kind == "none":
                assert "steps/tip_rest_pos" not in f and "episodes/initial_tip_rest_pos" not in f
                continue
            rest, pos = f["steps/tip_rest_pos"][:], f["steps/tip_pos"][:]
            assert np.array_equal(rest, [o.tip_rest_m for o in obs[1:]])
            assert np.array_equal(f["episodes/initial_tip_rest_pos"][0], obs[0].tip_rest_m)
        shift_mm = np.linalg.norm(pos - rest, axis=1) * 1e3
        assert shift_mm.max() > 0.3 and not np.allclose(shift_mm, shift_mm[0])   # the breath carries the tip
        with SessionReader(path) as r:
            assert np.array_equal(r.episode(0).rest_positions()[1:], rest)


def test_the_demonstrators_label_at_a_restored_moving_state_sees_the_same_phase():
    """DAgger and relabel label a state after restoring it: under motion the label must
    come from the same phase of the breath, so the restored twin gives the same label."""
    from twin.demonstrator import demonstrator_label
    from twin.mode import Mode

    with Twin("lung", moving("breathing")) as tw:
        obs = _drive(tw, 50)[-1]
        saved, label = tw.snapshot(), demonstrator_label(tw, obs, Mode.ADVANCE)
        later = _hold(tw, 40)
        back = tw.restore(saved)
        assert np.array_equal(back.tip_rest_m, obs.tip_rest_m)
        assert np.array_equal(demonstrator_label(tw, back, Mode.ADVANCE), label)
    assert not np.array_equal(later.tip_rest_m - later.tip_pos_m, obs.tip_rest_m - obs.tip_pos_m)
