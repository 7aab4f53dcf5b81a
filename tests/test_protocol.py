"""One episode protocol (`twin.protocol`): its rules on their own, and the same seed and
actions driven through every path that runs episodes (the demonstrator's own episodes,
`record`, `eval closed-loop` and DAgger, the Gymnasium environment) end alike."""

from types import SimpleNamespace

import numpy as np
import pytest

from twin.mode import Mode
from twin.phantoms import build_phantom
from twin.protocol import DEMONSTRATION_LIMITS, TRIAL_LIMITS, EpisodeJudge, EpisodeLimits, Outcome, Task


def _obs(pos, step, a_fwd=0.0, hz=20.0):
    pos = np.asarray(pos, float)       # a still wall: the tip in the still lumen is where it is
    return SimpleNamespace(tip_pos_m=pos, tip_rest_m=pos, action=np.array([a_fwd, 0.0, 0.0]), step=step,
                           time_s=step / hz)


@pytest.fixture(scope="module")
def colon():
    return build_phantom("colon")


def _path_point(colon, s_mm):
    return colon.path_to(0).point_at(s_mm * 1e-3)


def test_the_trigger_fires_once_at_its_fraction_and_back_at_the_start_ends_the_retraction(colon):
    start = _path_point(colon, colon.path_to(0).project(colon.start.center)[0] * 1e3)
    judge = EpisodeJudge(colon, Task.RETRACTION, _obs(start, 0), trigger_fraction=0.25, limits=TRIAL_LIMITS)
    s0 = judge.status.path_s_mm
    fired = []
    for k, s in enumerate(np.linspace(s0, judge.trigger_mm + 20, 40), start=1):
        v = judge.update(_obs(_path_point(colon, s), k, -40.0), Mode.ADVANCE)
        fired += [k] if v.trigger else []
        assert not v.done
    assert len(fired) == 1 and judge.triggered_at == fired[0]
    assert judge.update(_obs(_path_point(colon, judge.trigger_mm), 41, 50.0), Mode.RETRACT).outcome is None
    assert judge.switched_at == 41
    # back within the start region's extent along the lumen, tip beside the sphere: withdrawn
    back = judge.update(_obs(_path_point(colon, s0) + [0.0, colon.start.radius * 1.5, 0.0], 42, 50.0), Mode.RETRACT)
    assert back.outcome is Outcome.BACK_AT_START and back.outcome.success


def test_a_retraction_triggers_at_the_target_and_a_navigation_ends_there(colon):
    target = colon.targets[0].center
    nav = EpisodeJudge(colon, Task.NAVIGATION, _obs(colon.start.center, 0))
    assert nav.update(_obs(target, 1, -40.0), Mode.ADVANCE).outcome is Outcome.REACHED_TARGET
    ret = EpisodeJudge(colon, Task.RETRACTION, _obs(colon.start.center, 0), trigger_fraction=None)
    v = ret.update(_obs(target, 1, -40.0), Mode.ADVANCE)
    assert v.trigger and not v.done                      # forward navigation ends at the target only
    assert ret.update(_obs(target, 2, -40.0), Mode.ADVANCE).outcome is None   # still before the switch


def test_time_limits_and_a_stuck_tip(colon):
    hz, start = 20.0, colon.start.center
    nav = EpisodeJudge(colon, Task.NAVIGATION, _obs(start, 0), limits=EpisodeLimits(nav_max_s=1.0))
    outcomes = [nav.update(_obs(start, k, -40.0), Mode.ADVANCE).outcome for k in range(1, 21)]
    assert outcomes[:-1] == [None] * 19 and outcomes[-1] is Outcome.TIMEOUT
    ret = EpisodeJudge(colon, Task.RETRACTION, _obs(start, 0), trigger_fraction=0.5,
                       limits=EpisodeLimits(trigger_max_s=0.5, retract_max_s=0.25, episode_max_s=10.0))
    assert [ret.update(_obs(start, k, -40.0), Mode.ADVANCE).trigger for k in range(1, 11)] == [False] * 9 + [True]
    out = [ret.update(_obs(start, k, 50.0), Mode.RETRACT).outcome for k in range(11, 18)]
    assert out == [None] * 6 + [Outcome.TIMEOUT]             # never went in, so never back: 0.3 s > 0.25 s
    stuck = EpisodeJudge(colon, Task.NAVIGATION, _obs(start, 0), limits=EpisodeLimits(stuck_end_s=0.5))
    k = 0
    while not (v := stuck.update(_obs(start, k := k + 1, -40.0), Mode.ADVANCE)).done:
        assert k < 100
    assert v.outcome is Outcome.STUCK and stuck.stuck_steps == round(0.5 * hz)
    assert TRIAL_LIMITS.max_steps(Task.RETRACTION, hz) == 1000 and TRIAL_LIMITS.max_steps(Task.NAVIGATION, hz) == 1200
    assert DEMONSTRATION_LIMITS.max_steps(Task.RETRACTION, hz) == 1500


# -- the same actions through every path -----------------------------------------------------
SEED, FRACTION = 3, 0.4
LIMITS = EpisodeLimits(nav_max_s=None, trigger_max_s=None, retract_max_s=None, episode_max_s=45.0)


class Replay:
    """A control source that plays back actions by step (a teleop `Device`)."""

    def __init__(self, actions):
        from teleop.devices.base import Device, DeviceOutput

        class _Replay(Device):
            def get_action(self, ctx):
                return DeviceOutput(np.array(actions[ctx.obs.step]))
        self.device = _Replay(None)


@pytest.fixture(scope="module")
def demonstrated():
    """The demonstrator's retraction episode (trigger at FRACTION of the way), its actions and result."""
    from twin.episode import run_demonstrator_episode
    from twin.sim import Twin

    actions = []
    with Twin("colon", render=False) as twin:
        res = run_demonstrator_episode(twin, SEED, max_steps=int(LIMITS.episode_max_s * 20), trigger_fraction=FRACTION,
                                       on_step=lambda obs, *_: actions.append(obs.action.copy()))
        again = run_demonstrator_episode(twin, SEED, max_steps=int(LIMITS.episode_max_s * 20),
                                         trigger_fraction=FRACTION, act=lambda obs, mode: actions[obs.step])
    assert res.outcome is Outcome.BACK_AT_START and again == res
    return actions, res


def _loop(twin, actions):
    from teleop.control_loop import ControlLoop

    return ControlLoop(twin, Replay(actions).device, render=False)


def test_the_same_actions_end_alike_through_every_path(demonstrated):
    from endolift.runtime.episode import run_protocol_episode
    from teleop.gym_env import EndoscopeEnv, EpisodeConfig
    from teleop.recording import TRIGGERED, EpisodePlan, run_episode
    from teleop.supervision import MONITOR
    from twin.sim import Twin

    actions, res = demonstrated
    steps = res.steps_forward + res.steps_back
    with Twin("colon", render=False) as twin:
        recorded = run_episode(_loop(twin, actions), EpisodePlan(0, SEED, TRIGGERED, "normal navigation", FRACTION,
                                                                 MONITOR), LIMITS)
        trial = run_protocol_episode(_loop(twin, actions), SEED, Task.RETRACTION, MONITOR, FRACTION, LIMITS)
    assert recorded["outcome"] == trial.outcome == res.outcome == Outcome.BACK_AT_START
    assert recorded["steps"] == trial.steps == steps
    assert recorded["triggered_at_step"] == trial.triggered_at_step == res.steps_forward     # the last advance
    assert trial.switched_at_step == res.steps_forward + 1             # the next step is under retraction
    env = EndoscopeEnv("colon", frame_px=32, episode=EpisodeConfig(limits=LIMITS))
    try:
        obs, info = env.reset(seed=SEED, options={"trigger_fraction": FRACTION})
        for k, a in enumerate(actions, start=1):
            obs, reward, terminated, truncated, info = env.step(a)
            if terminated:
                break
    finally:
        env.close()
    assert k == steps and info["outcome"] == Outcome.BACK_AT_START and info["success"] and reward == 1.0
    assert info["switched_at_step"] == res.steps_forward               # set after that step: the next is retraction
