"""The twin as a Gymnasium environment: Gymnasium's own checker on the three phantoms and
a user's mesh, seeding, the demonstrator as a policy through the API (navigation, and a
triggered retraction switching the instruction mid-episode), rendering, two
environments in an AsyncVectorEnv, and `gym.make` from a fresh interpreter with nothing of
ours imported (the installed start-up hook registers the ids)."""

import multiprocessing
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from teleop.gym_env import EpisodeConfig
from teleop.gym_registration import PHANTOM_IDS
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION
from twin.errors import TwinError
from twin.phantoms.user_like import make


def _rollout(env, seed, options=None, limit=1500):
    obs, info = env.reset(seed=seed, options=options)
    rewards, infos = [], [info]
    for _ in range(limit):
        obs, r, terminated, truncated, info = env.step(env.unwrapped.demonstrator_action())
        assert env.observation_space.contains(obs)
        rewards.append(r)
        infos.append(info)
        if terminated or truncated:
            return np.array(rewards), infos, terminated
    pytest.fail("no episode end")


@pytest.mark.parametrize("env_id", sorted(PHANTOM_IDS.values()))
def test_gymnasium_check_env_passes(env_id):
    env = gym.make(env_id, frame_px=64)
    check_env(env.unwrapped, skip_render_check=True)
    assert env.spec.max_episode_steps == 1500
    env.close()


def test_a_custom_mesh_passes_check_env_and_is_driven_in(tmp_path, monkeypatch):
    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path / "cache"))
    mesh, centerline = make("s-curve", "cad", tmp_path, fmt="stl")
    env = gym.make("EndoLIFT/Colon-v0", mesh=str(mesh), centerline=str(centerline), frame_px=64)
    check_env(env.unwrapped, skip_render_check=True)
    rewards, infos, terminated = _rollout(env, seed=0)
    assert terminated and infos[-1]["success"] and infos[-1]["at_target"] and rewards.sum() == 1.0
    env.close()


@pytest.fixture(scope="module")
def colon():
    env = gym.make("EndoLIFT/Colon-v0", frame_px=96, render_mode="rgb_array",
                   episode=EpisodeConfig(progress_per_mm=0.01))
    yield env
    env.close()


def test_spaces_units_and_seeded_resets(colon):
    a = colon.action_space
    assert a.shape == (3,) and a.high.tolist() == [60.0, 150.0, 150.0] and np.all(a.low == -a.high)
    obs, info = colon.reset(seed=7)
    assert obs["rgb"].shape == (96, 96, 3) and obs["rgb"].dtype == np.uint8 and obs["mode"] == 0
    assert info["instruction"] == FORWARD_NAVIGATION and abs(obs["depth_mm"][0]) <= 3.0
    again, info2 = colon.reset(seed=7)
    assert info2["target"] == info["target"]
    for k in obs:
        assert np.array_equal(obs[k], again[k]), k
    steps = [colon.step(np.array([-40.0, 0.0, 10.0], np.float32)) for _ in range(10)]
    assert steps[-1][0]["depth_mm"][0] > obs["depth_mm"][0] + 15.0          # a_fwd < 0 advances 2 mm a step
    assert steps[-1][0]["bend_deg"][1] > obs["bend_deg"][1]                  # a_lr > 0 bends right


def test_the_demonstrator_navigates_through_the_api(colon):
    rewards, infos, terminated = _rollout(colon, seed=1)
    last = infos[-1]
    assert terminated and last["success"] and last["at_target"] and last["instruction"] == FORWARD_NAVIGATION
    # sparse success plus 0.01 per mm of progress along the lumen
    assert rewards[-1] > 1.0 and rewards.sum() == pytest.approx(1.0 + 0.01 * (last["path_mm"] - infos[0]["path_mm"]))
    frame = colon.render()
    assert frame.shape == (480, 960, 3) and frame.dtype == np.uint8
    assert np.array_equal(frame[:, :480], colon.unwrapped.twin_obs.rgb)    # tip view | outside view
    assert frame[:, 480:].std() > 10


def test_a_triggered_retraction_switches_the_instruction_mid_episode(colon):
    rewards, infos, terminated = _rollout(colon, seed=2, options={"trigger_fraction": 0.5})
    k = infos[-1]["switched_at_step"]
    assert terminated and infos[-1]["success"] and infos[-1]["retracted"] and k is not None
    assert infos[-1]["instruction"] == URGENT_RETRACTION
    assert [i["instruction"] for i in infos[:k]] == [FORWARD_NAVIGATION] * k
    assert not any(i["at_target"] for i in infos[:k])                       # switched on the way, not at the end
    # shaping: progress in, then progress back out, and the success once back
    assert rewards[:k].sum() > 0 and rewards[k:-1].sum() > 0


def test_set_instruction_turns_the_scoring_around(colon):
    obs, _ = colon.reset(seed=3)
    for _ in range(20):
        obs, r, *_ = colon.step(np.array([-40.0, 0.0, 0.0], np.float32))
    assert r > 0 and obs["mode"] == 0                       # advancing is progress under navigation
    colon.unwrapped.set_instruction(URGENT_RETRACTION)
    obs, r, *_, info = colon.step(np.array([-40.0, 0.0, 0.0], np.float32))
    assert r < 0 and obs["mode"] == 1 and info["instruction"] == URGENT_RETRACTION
    with pytest.raises(ValueError, match="unknown instruction"):
        colon.unwrapped.set_instruction("go sideways")


def test_two_environments_step_in_an_async_vector_env():
    # spawned workers import nothing of ours before gymnasium: the start-up hook registers the id
    envs = gym.vector.AsyncVectorEnv([lambda: gym.make("EndoLIFT/Lung-v0", frame_px=32)] * 2,
                                     context="spawn")
    try:
        obs, info = envs.reset(seed=[0, 1])
        assert obs["rgb"].shape == (2, 32, 32, 3) and obs["motors"].shape == (2, 4)
        envs.call("set_instruction", URGENT_RETRACTION)
        for _ in range(5):
            obs, r, term, trunc, info = envs.step(np.tile(np.array([-40.0, 0.0, 0.0], np.float32), (2, 1)))
        assert obs["mode"].tolist() == [1, 1] and list(info["instruction"]) == [URGENT_RETRACTION] * 2
        assert np.all(obs["depth_mm"][:, 0] > 5.0)
    finally:
        envs.close()


def _twin_in_child(queue):
    from twin.sim import Twin

    try:
        Twin("colon").close()
        queue.put("made")
    except TwinError as e:
        queue.put(str(e))


def test_a_forked_worker_is_told_to_spawn_instead_of_hanging(colon):
    ctx = multiprocessing.get_context("fork")       # this process has the EGL renderer running (colon)
    queue = ctx.Queue()
    proc = ctx.Process(target=_twin_in_child, args=(queue,))
    proc.start()
    message = queue.get(timeout=120)
    proc.join(30)
    assert "start worker processes with 'spawn'" in message


@pytest.mark.parametrize("env_id", ["EndoLIFT/Stomach-v0", "teleop.gym_env:EndoLIFT/Stomach-v0"])
def test_gym_make_from_a_fresh_interpreter(env_id, tmp_path):
    # the README's line; run outside the checkout, so it is the installed project that answers
    code = ("import sys; import gymnasium as gym; "
            f"env = gym.make('{env_id}', frame_px=32); obs, info = env.reset(seed=0); "
            "print(obs['rgb'].shape, info['instruction'], 'teleop.gym_env' in sys.modules); env.close()")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "(32, 32, 3) forward navigation True"


def test_the_start_up_hook_registers_only_once_gymnasium_is_imported(tmp_path):
    code = ("import sys; print('gymnasium' in sys.modules, 'teleop' in sys.modules); "
            "import gymnasium as gym; print(sorted(i for i in gym.registry if i.startswith('EndoLIFT/')), "
            "'teleop.gym_env' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.splitlines() == ["False False", f"{sorted(PHANTOM_IDS.values())} False"]


def test_pytest_in_the_environment_sees_no_early_import_of_our_plugin_package(tmp_path):
    # run from the checkout, whose egg-info lists our packages: pytest marks them for
    # assertion rewriting (for the replay plugin) and warns about any imported before it
    (tmp_path / "test_x.py").write_text("def test_x():\n    assert 1 + 1 == 2\n")
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(tmp_path / "test_x.py")],
                       capture_output=True, text=True, timeout=120, cwd=Path(__file__).parents[1])
    assert r.returncode == 0 and "1 passed" in r.stdout, r.stdout[-2000:] + r.stderr[-2000:]
    assert "already imported" not in r.stdout + r.stderr
