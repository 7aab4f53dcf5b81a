"""Any number of twins render in one process as each would alone (`twin.egl_context`):
PyBullet's EGL plugin makes its context current only once, so a second twin used to draw
the first one's frames in its own context, and closing it left the first with none."""

import gymnasium as gym
import numpy as np
import pytest

from twin.sim import Twin

ACTIONS = [[-40.0, 0.0, 30.0]] * 4 + [[-40.0, 60.0, -60.0]] * 4


def _drive(twin, seed):
    frames = [twin.reset(seed=seed).rgb.copy()]
    frames += [twin.step(a).rgb.copy() for a in ACTIONS]
    return frames


@pytest.fixture(scope="module")
def alone():
    """Each phantom's frames from a twin that was the only one in the process."""
    out = {}
    for phantom, seed in (("colon", 0), ("lung", 1)):
        with Twin(phantom) as twin:
            assert twin.renderer_name == "egl"
            out[phantom] = _drive(twin, seed)
    return out


def test_two_twins_alive_render_as_each_alone(alone):
    with Twin("colon") as colon, Twin("lung") as lung:
        frames = {"colon": [colon.reset(seed=0).rgb.copy()], "lung": [lung.reset(seed=1).rgb.copy()]}
        for a in ACTIONS:                       # interleaved, each step of one between two of the other
            frames["colon"].append(colon.step(a).rgb.copy())
            frames["lung"].append(lung.step(a).rgb.copy())
    for phantom in frames:
        for k, (got, want) in enumerate(zip(frames[phantom], alone[phantom])):
            assert np.array_equal(got, want), (phantom, k, np.abs(got.astype(int) - want).max())


def test_closing_one_twin_leaves_the_other_rendering(alone):
    colon = Twin("colon")
    try:
        colon.reset(seed=0)
        with Twin("lung") as lung:
            lung.reset(seed=1)
            colon.step(ACTIONS[0])           # the colon drew last: the lung closes from another context
        assert np.array_equal(_drive(colon, 0)[-1], alone["colon"][-1])
    finally:
        colon.close()


def test_a_sync_vector_env_gives_each_env_its_own_frames():
    action = np.array([-40.0, 0.0, 20.0], np.float32)
    single, ref = gym.make("EndoLIFT/Lung-v0", frame_px=64), []
    try:
        for seed in (5, 6):
            ref.append((single.reset(seed=seed)[0]["rgb"], single.step(action)[0]["rgb"]))
    finally:
        single.close()
    envs = gym.vector.SyncVectorEnv([lambda: gym.make("EndoLIFT/Lung-v0", frame_px=64)] * 2)
    try:
        first = envs.reset(seed=[5, 6])[0]["rgb"]
        second = envs.step(np.stack([action, action]))[0]["rgb"]
    finally:
        envs.close()
    for k in range(2):
        assert np.array_equal(first[k], ref[k][0]) and np.array_equal(second[k], ref[k][1]), k
