"""Scope kinematics and motor conventions: a_fwd < 0 advances, the bend reaches its
commanded angle (constant curvature), motors M1/M2 are paired, limits clip and count."""

import numpy as np
import pytest

from twin.errors import ActionError


def _start(tw):
    return tw.reset(seed=0, options={"depth_mm": 0.0, "bend_deg": (0.0, 0.0)})


def test_negative_a_fwd_advances_along_the_entry(colon_twin):
    tw = colon_twin
    obs0 = _start(tw)
    for _ in range(5):
        obs = tw.step([-40.0, 0.0, 0.0], render=False)
    moved = (obs.tip_pos_m - obs0.tip_pos_m) @ tw.axis
    assert moved == pytest.approx(5 * 40 * tw.cfg.scope.mm_per_unit * 1e-3, abs=1.5e-3)
    assert obs.depth_mm == pytest.approx(10.0, abs=1.0)
    assert obs.motors[0] == pytest.approx(-200.0) and obs.motors[1] == pytest.approx(200.0)
    for _ in range(5):
        obs = tw.step([40.0, 0.0, 0.0], render=False)
    assert obs.depth_mm == pytest.approx(0.0, abs=1.0)


@pytest.fixture(scope="module")
def stomach_body_state():
    """The scope driven by the demonstrator into the wide stomach body, bend straightened:
    room for a full bend without touching the wall."""
    from twin.demonstrator import Demonstrator
    from twin.sim import Twin
    from twin.mode import Mode

    tw = Twin("stomach", render=False)
    obs = tw.reset(seed=0)
    ex = Demonstrator.for_twin(tw)
    while tw.paths[tw.target].project(obs.tip_pos_m)[0] < 0.16:
        obs = tw.step(ex.act(obs, Mode.ADVANCE))
    sc = tw.cfg.scope
    for _ in range(40):   # straighten
        obs = tw.step([0.0, *np.clip(-obs.bend_deg / sc.deg_per_unit, -150, 150)])
    yield tw, tw.snapshot()
    tw.close()


@pytest.mark.parametrize("axis,target_deg", [(1, 90.0), (1, -60.0), (2, 75.0), (2, -90.0)])
def test_bend_reaches_commanded_angle(stomach_body_state, axis, target_deg):
    """Away from the wall the bending section settles at the commanded bend, each of its
    joints carrying an equal share (constant curvature)."""
    import pybullet as pb

    tw, state = stomach_body_state
    obs = tw.restore(state)
    sc = tw.cfg.scope
    base = obs.bend_deg[axis - 1]
    units = (target_deg - base) / sc.deg_per_unit
    steps = int(np.ceil(abs(units) / sc.max_step_units[axis]))
    a = np.zeros(3)
    a[axis] = units / steps
    for _ in range(steps + 10):
        obs = tw.step(a if steps > 0 else np.zeros(3), render=False)
        steps -= 1
    assert obs.tip_contact_force_n < 0.3         # at most grazing the wall
    assert obs.bend_deg[axis - 1] == pytest.approx(target_deg, abs=2.0)
    joints = tw.layout.bend_x if axis == 1 else tw.layout.bend_y
    q = np.degrees([pb.getJointState(tw.body, j, physicsClientId=tw.client)[0] for j in joints])
    assert len(joints) >= 8
    assert np.allclose(q, target_deg / len(joints), atol=0.5)


def test_positive_a_ud_turns_the_view_up_and_a_lr_right(colon_twin):
    tw = colon_twin
    _start(tw)
    _, rot0 = tw.tip_pose()
    for _ in range(5):
        tw.step([0.0, 150.0, 0.0], render=False)
    _, rot = tw.tip_pose()
    assert rot[:, 2] @ (-rot0[:, 1]) > 0.15      # forward axis now points to the old "up"
    _start(tw)
    for _ in range(5):
        tw.step([0.0, 0.0, 150.0], render=False)
    _, rot = tw.tip_pose()
    assert rot[:, 2] @ rot0[:, 0] > 0.15         # ... and to the old "right"


def test_action_beyond_limits_is_clipped_and_counted(colon_twin):
    tw = colon_twin
    _start(tw)
    obs = tw.step([-500.0, 0.0, 0.0], render=False)
    assert obs.clipped and tw.clip_count == 1
    assert obs.action[0] == pytest.approx(-tw.cfg.scope.max_step_units[0])
    obs = tw.step([-10.0, 0.0, 0.0], render=False)
    assert not obs.clipped and tw.clip_count == 1


@pytest.mark.parametrize("bad", [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf]])
def test_nan_or_inf_action_is_rejected_with_a_clear_error(colon_twin, bad):
    tw = colon_twin
    _start(tw)
    before = tw.motors.copy()
    with pytest.raises(ActionError, match="NaN or inf"):
        tw.step(bad)
    assert np.array_equal(tw.motors, before)


def test_action_with_wrong_length_is_rejected(colon_twin):
    with pytest.raises(ActionError, match="3 values"):
        colon_twin.step([1.0, 2.0])


def test_reset_refuses_a_target_that_does_not_exist(colon_twin):
    from twin.errors import TwinError

    with pytest.raises(TwinError, match="target 5 does not exist"):
        colon_twin.reset(seed=0, options={"target": 5})
