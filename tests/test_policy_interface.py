"""The one policy interface: loading any policy from a spec, a user's own class in closed
loop, input ablations on their way to the policy, and the routers in front of a frozen
EndoLIFT."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from endolift.errors import PolicyError
from endolift.evaluation.closed_loop import ClosedLoopConfig, format_tables, run_closed_loop
from endolift.policy import SHIPPED, Policy
from endolift.policies import load_policy, policy_label
from endolift.policy.interface import Chunk, PolicyInputs, as_chunk
from endolift.runtime.policy_runtime import LOCKSTEP, PolicyRuntime, RuntimeConfig
from teleop.control_loop import ControlLoop
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION
from twin.protocol import EpisodeLimits

ROOT = Path(__file__).resolve().parents[1]
FOLLOWER = "examples.route_follower:RouteFollower"


class Spy:
    """Records every input it is given; advances slowly straight on."""

    inputs = PolicyInputs(proprio=True, route=True)
    seen: list = []

    def predict(self, rgb, instruction, prev_action, seed=0, proprio=None, route=None) -> Chunk:
        rgb = np.asarray(rgb)
        Spy.seen.append((rgb.copy(), list(instruction), np.asarray(proprio).copy(), np.asarray(route).copy()))
        norm = np.zeros((len(instruction), 32, 3))
        norm[..., 0] = -0.5
        return as_chunk(norm, self.inputs.action_scale, False)


class NotAPolicy:
    def act(self, obs):
        return np.zeros(3)


def test_load_policy_takes_a_folder_a_class_and_a_class_with_its_argument(monkeypatch):
    monkeypatch.chdir(ROOT)
    shipped = load_policy(str(SHIPPED))
    assert isinstance(shipped, Policy) and shipped.spec == str(SHIPPED)
    assert shipped.inputs.proprio and shipped.inputs.route and shipped.inputs.instruction == "text"
    follower = load_policy(FOLLOWER)
    assert follower.spec == FOLLOWER and follower.speed == 0.6 and policy_label(FOLLOWER) == "RouteFollower"
    assert load_policy(FOLLOWER + "=0.25").speed == 0.25
    chunk = follower.predict(np.zeros((480, 480, 3), np.uint8), URGENT_RETRACTION, [0, 0, 0],
                             proprio=np.zeros(6), route=[0.5, 0.0, 0.8])
    assert chunk.motor.shape == (32, 3) and chunk.motor[0, 0] > 0          # retracts
    assert policy_label(str(SHIPPED)) == "endolift-cpu-dagger"


@pytest.mark.parametrize("spec, message", [
    ("no/such/folder", "policy folder no/such/folder does not exist"),
    ("no_such_module:Thing", "cannot import 'Thing' from 'no_such_module'"),
    ("tests.test_policy_interface:NotAPolicy", "does not implement the policy interface"),
    ("examples.route_follower:RouteFollower=fast", "building it raised ValueError"),
])
def test_a_bad_policy_spec_is_one_line_that_names_it(spec, message, monkeypatch):
    monkeypatch.chdir(ROOT)
    with pytest.raises(PolicyError, match=message) as e:
        load_policy(spec)
    assert "\n" not in str(e.value)


def test_ablations_replace_the_inputs_on_their_way_to_the_policy(colon_twin):
    """grey frames, the route straight ahead, proprioception at its first value; intact otherwise."""
    runs = {}
    for ablate in ((), ("frames", "route", "proprio")):
        Spy.seen = []
        runtime = PolicyRuntime(Spy(), RuntimeConfig(inference=LOCKSTEP, lockstep_delay_steps=0, ablate=ablate))
        with runtime:
            loop = ControlLoop(colon_twin, runtime, render=False)
            loop.start_episode(3, instruction=FORWARD_NAVIGATION)
            for _ in range(40):
                loop.step()
        runs[ablate] = list(Spy.seen)
    intact, ablated = runs[()], runs[("frames", "route", "proprio")]
    assert len(intact) == len(ablated) >= 4
    assert all(rgb.std() > 5 for rgb, *_ in intact)
    assert all((rgb == 128).all() for rgb, *_ in ablated)
    assert all(np.array_equal(r, [0.0, 0.0, 1.0]) for *_, r in ablated)
    assert all(np.array_equal(p, ablated[0][2]) for _, _, p, _ in ablated)
    assert not all(np.array_equal(p, intact[0][2]) for _, _, p, _ in intact)      # depth changes as it advances
    assert len({tuple(np.round(r, 4)) for *_, r in intact}) > 1


def test_an_ablation_of_an_input_the_policy_does_not_read_is_refused():
    class FrameOnly(Spy):
        inputs = PolicyInputs()

    with pytest.raises(PolicyError, match="does not read route"):
        PolicyRuntime(FrameOnly(), RuntimeConfig(ablate=("route",)))
    with pytest.raises(ValueError, match="unknown ablation 'sound'"):
        RuntimeConfig(ablate=("sound",))


def test_a_users_own_policy_drives_in_closed_loop_beside_its_ablation(tmp_path, monkeypatch):
    """The example class through `eval closed-loop` as a user runs it; it never looks at the
    frame, so grey frames change nothing: the two arms' trials are step for step the same."""
    monkeypatch.chdir(ROOT)
    cfg = ClosedLoopConfig(phantoms=("colon",), trials=1, workers=1, ablate=((), ("frames",)),
                           limits=EpisodeLimits(nav_max_s=14.0, trigger_max_s=8.0, retract_max_s=12.0))
    rep = run_closed_loop(cfg, {"RouteFollower": FOLLOWER}, tmp_path, progress=False)
    assert set(rep["overall"]) == {"RouteFollower", "RouteFollower [frames]"}
    by_arm = {arm: [(r["mode"], r["outcome"], r["steps"]) for r in rep["trials"] if r["policy"] == arm]
              for arm in rep["overall"]}
    assert by_arm["RouteFollower"] == by_arm["RouteFollower [frames]"]
    nav = [r for r in rep["trials"] if r["mode"] == "navigation" and r["policy"] == "RouteFollower"][0]
    assert nav["success"] and nav["outcome"] == "reached target"
    assert rep["config"]["ablate"] == [[], ["frames"]]
    assert "RouteFollower [frames]" in format_tables(rep) and "Fisher" in format_tables(rep)
    assert (tmp_path / "RouteFollower_frames").is_dir()


def test_the_cli_refuses_an_unknown_ablation_in_one_line(tmp_path):
    out = subprocess.run([sys.executable, "-m", "endolift.cli", "eval", "closed-loop", "--ablate", "none,sound",
                          "--out", str(tmp_path)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode != 0
    assert out.stderr.strip().splitlines()[-1].endswith(
        "--ablate: unknown input 'sound'; choose from none, frames, route, proprio "
        "(join with + to ablate several at once, separate arms with commas)")


def test_routers_fitted_on_the_five_anchors_send_canonical_strings_to_the_policy():
    from endolift.baselines.routers import ANCHORS, KeywordRouter, TfidfRouter
    from endolift.evaluation.offline import router_accuracy

    Spy.seen = []
    keyword, tfidf = KeywordRouter(Spy()), TfidfRouter(Spy())
    assert keyword.keywords == ["retraction", "urgent"]
    for router in (keyword, tfidf):
        assert list(router.route(list(ANCHORS))) == [False] * 4 + [True]
        assert router.inputs.instruction == "text" and router.inputs.route
    tfidf.predict(np.zeros((2, 64, 64, 3), np.uint8), ["pull back now", "retraktion please"], [0, 0, 0],
                  proprio=np.zeros(6), route=[0, 0, 1])
    keyword.predict(np.zeros((2, 64, 64, 3), np.uint8), ["pull back now", "retraktion please"], [0, 0, 0],
                    proprio=np.zeros(6), route=[0, 0, 1])
    assert [s[1] for s in Spy.seen] == [[FORWARD_NAVIGATION, URGENT_RETRACTION], [FORWARD_NAVIGATION] * 2]
    acc = router_accuracy(keyword)
    assert acc["all_unseen"] == pytest.approx(24 / 44)         # the paper's keyword router: 54.5 %
    assert set(acc) == {"english", "chinese", "oral", "noisy", "long", "all_unseen"}
    json.dumps(router_accuracy(tfidf))


def test_any_policy_drives_the_gymnasium_environment(monkeypatch):
    """The user's class as a Gym agent: it reaches the colon target from reset(seed=0), and
    the runtime's receding horizon holds (a new chunk every 8 steps)."""
    import gymnasium as gym

    from endolift.runtime.gym_agent import GymAgent

    monkeypatch.chdir(ROOT)
    env = gym.make("EndoLIFT/Colon-v0", frame_px=64)
    try:
        agent = GymAgent(load_policy(FOLLOWER))
        plans = []
        follower_predict = agent.policy.predict
        agent.policy.predict = lambda *a, **k: (plans.append(1), follower_predict(*a, **k))[1]
        obs, info = env.reset(seed=0)
        for step in range(1, 600):
            obs, reward, terminated, truncated, info = env.step(agent.act(env, obs, info))
            if terminated or truncated:
                break
        assert terminated and info["success"] and info["outcome"] == "reached target"
        assert len(plans) == -(-step // 8)
    finally:
        env.close()
