"""The route cue (`twin.route`): where the planned route goes on, in the camera frame,
live from the twin and offline from a session's recorded tip poses, and through the
policy's state (loader, mirror, widening a policy trained without it)."""

import shutil

import h5py
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from endolift.training.data import LoaderConfig, SessionDataset
from sessions import TRIGGERED, plan, record_short
from teleop.errors import SessionError
from twin.centerline import Centerline
from twin.route import RouteConfig, route_cue


def _camera(forward, right):
    """Quaternion of camera axes (columns right, down, forward) in world."""
    forward, right = np.asarray(forward, float), np.asarray(right, float)
    return Rotation.from_matrix(np.stack([right, np.cross(forward, right), forward], axis=1)).as_quat()


def test_the_cue_points_where_the_route_goes_seen_from_the_tip():
    # a straight route along world x, 200 mm long
    path = Centerline(np.linspace([0, 0, 0], [0.2, 0, 0], 41), 0.01)
    on_axis = _camera([1, 0, 0], [0, -1, 0])
    assert np.allclose(route_cue(path, [0.05, 0, 0], on_axis), [0, 0, 1], atol=1e-6)
    # the tip 10 mm to the route's left (world +y is the camera's left): the route ahead
    # is to the right, at atan(10 / 30)
    cue = route_cue(path, [0.05, 0.01, 0], on_axis)
    assert cue[0] > 0 and abs(cue[1]) < 1e-6 and np.isclose(np.degrees(np.arctan2(cue[0], cue[2])), 18.43, atol=0.01)
    # the camera looking along world y, the route to its right; looking back, behind it
    assert route_cue(path, [0.05, 0, 0], _camera([0, 1, 0], [1, 0, 0]))[0] > 0.99
    assert route_cue(path, [0.05, 0, 0], _camera([-1, 0, 0], [0, 1, 0]))[2] < -0.99
    # the look-ahead distance is the configured one; past the route's end it stays at the end
    near = route_cue(path, [0.05, 0.01, 0], on_axis, RouteConfig(lookahead_mm=10.0))
    assert np.isclose(np.degrees(np.arctan2(near[0], near[2])), 45.0, atol=0.01)
    assert route_cue(path, [0.21, 0, 0], on_axis)[2] < -0.99
    # batches: [N, 3] and [N, 4] in, [N, 3] unit vectors out
    batch = route_cue(path, [[0.05, 0, 0], [0.05, 0.01, 0]], [on_axis, on_axis])
    assert batch.shape == (2, 3) and np.allclose(np.linalg.norm(batch, axis=1), 1, atol=1e-6)


def test_the_twin_start_pose_looks_along_its_route(colon_twin):
    obs = colon_twin.reset(seed=3)
    cue = route_cue(colon_twin.paths[obs.target], obs.tip_pos_m, obs.tip_quat_xyzw)
    assert cue[2] > 0.9


@pytest.fixture(scope="module")
def folder(colon_twin, tmp_path_factory):
    d = tmp_path_factory.mktemp("route")
    record_short(colon_twin, d / "a.h5", [plan(0, 1), plan(1, 2, TRIGGERED, trigger_fraction=0.3)], max_steps=30)
    return d


def test_the_loader_puts_the_cue_of_each_frames_pose_last_in_the_state(folder, colon_twin):
    from endolift.training.mirror import mirror_sample
    from teleop.sessions.reader import SessionReader

    ds = SessionDataset(folder, "all", LoaderConfig(image_size=64, proprio=True, route=True))
    plain = SessionDataset(folder, "all", LoaderConfig(image_size=64, proprio=True))
    s = ds[5]
    assert s["state"].shape == (12,) and torch.equal(s["state"][:9], plain[5]["state"])
    e, t = ds.locate(5)
    ref = ds.episodes[e]
    with SessionReader(ref.file) as r:
        ep = r.episode(ref.episode)
    # the frame of step 5 was seen from the pose after step 4
    want = route_cue(colon_twin.paths[ep.target], ep.steps["tip_pos"][t - 1], ep.steps["tip_quat"][t - 1])
    assert np.allclose(s["state"][9:].numpy(), want, atol=1e-6)
    # mirrored: the cue's x with the left/right quantities, its y with the up/down ones
    lr, ud = mirror_sample(s, True, False), mirror_sample(s, False, True)
    assert torch.equal(lr["state"][[2, 6, 8, 9]], -s["state"][[2, 6, 8, 9]])
    assert torch.equal(lr["state"][[0, 1, 3, 4, 5, 7, 10, 11]], s["state"][[0, 1, 3, 4, 5, 7, 10, 11]])
    assert torch.equal(ud["state"][[1, 5, 7, 10]], -s["state"][[1, 5, 7, 10]])
    assert torch.equal(ud["state"][[0, 2, 3, 4, 6, 8, 9, 11]], s["state"][[0, 2, 3, 4, 6, 8, 9, 11]])
    # without proprioception the cue follows the previous action
    short = SessionDataset(folder, "all", LoaderConfig(image_size=64, route=True))[5]
    assert short["state"].shape == (6,) and torch.equal(short["state"][3:], s["state"][9:])
    assert torch.equal(mirror_sample(short, True, False)["state"][[2, 3]], -short["state"][[2, 3]])


def test_a_session_without_a_planned_route_is_refused_in_one_line(folder, tmp_path):
    real = tmp_path / "real.h5"
    shutil.copy(next(folder.glob("*.h5")), real)
    with h5py.File(real, "a") as f:
        f.attrs["origin"] = "real"
    with pytest.raises(SessionError, match="route cue needs a twin session") as e:
        SessionDataset([real], "all", LoaderConfig(image_size=64, route=True))
    assert "\n" not in str(e.value)


def test_a_policy_trained_without_the_cue_is_widened_to_the_same_output():
    from endolift.policy.config import preset
    from endolift.policy.model import EndoLIFT
    from endolift.policy.policy import Policy
    from endolift.runtime.policy_runtime import PolicyRuntime
    from endolift.errors import PolicyError
    from teleop.devices.base import ControlContext

    torch.manual_seed(0)
    model = EndoLIFT(preset("dummy")).eval()
    rgb = np.random.default_rng(0).integers(0, 255, (32, 32, 3), dtype=np.uint8)
    before = Policy(model).predict(rgb, "forward navigation", [10.0, -20.0, 30.0], seed=4).motor
    model.add_route_input()
    assert model.cfg.route and model.cfg.state_dim == 6
    policy = Policy(model)
    with pytest.raises(PolicyError, match="route cue"):
        policy.predict(rgb, "forward navigation", [10.0, -20.0, 30.0], seed=4)
    after = policy.predict(rgb, "forward navigation", [10.0, -20.0, 30.0], seed=4, route=[0.3, -0.2, 0.93]).motor
    assert np.array_equal(before, after)
    # the runtime takes the planned route from the twin, and says so when there is none
    with pytest.raises(PolicyError, match="no planned route"):
        PolicyRuntime(policy)._route(ControlContext(obs=None, mode=None, instruction="forward navigation", twin=None))


def test_a_misregistered_route_turns_the_cue_by_at_most_its_offset(colon_twin):
    from endolift.policy.config import preset
    from endolift.policy.model import EndoLIFT
    from endolift.policy.policy import Policy
    from endolift.runtime.policy_runtime import PolicyRuntime, RuntimeConfig
    from teleop.devices.base import ControlContext
    from twin.mode import Mode

    model = EndoLIFT(preset("dummy")).eval()
    model.add_route_input()
    obs = colon_twin.reset(seed=3)
    ctx = ControlContext(obs, Mode.ADVANCE, "forward navigation", colon_twin)
    cue = lambda mm, seed: PolicyRuntime(Policy(model), RuntimeConfig(route_error_mm=mm, seed=seed))._route(ctx)  # noqa: E731
    exact = cue(0.0, 1)
    assert np.allclose(exact, route_cue(colon_twin.paths[obs.target], obs.tip_pos_m, obs.tip_quat_xyzw))
    angles = [np.degrees(np.arccos(np.clip(cue(5.0, seed) @ exact, -1, 1))) for seed in range(1, 6)]
    # 5 mm off a route 30 mm ahead: a few degrees, never more than atan(5 / 25)
    assert all(0.5 < a < 11.4 for a in angles) and len(set(np.round(angles, 6))) == 5
    assert np.array_equal(cue(5.0, 2), cue(5.0, 2))
