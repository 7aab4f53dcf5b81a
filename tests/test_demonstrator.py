"""The demonstrator: it reaches the target and returns to the start in every phantom, steers
proportionally (never at the motor limit, unlike the first, centerline demonstrator),
straightens the tip under urgent retraction, and reports each back-off with its reason."""

import numpy as np
import pytest

from twin.episode import run_demonstrator_episode
from twin.errors import TwinError
from twin.sim import Twin


@pytest.mark.slow
@pytest.mark.parametrize("phantom,seeds,need", [("colon", range(6), 5), ("stomach", range(3), 3)])
def test_demonstrator_advances_to_target_and_retracts_to_start(phantom, seeds, need):
    # measured on seeds 0-29: colon 29/30 (one seed stays at an S-bend: 0 on an AVX-512 machine, 2 on an
    # AVX2 one), stomach 30/30; an episode that succeeds takes at most 700 steps on these seeds
    ok = 0
    with Twin(phantom, render=False) as tw:
        for seed in seeds:
            res = run_demonstrator_episode(tw, seed=seed, max_steps=900)
            ok += res.success
            assert not res.success or (res.steps_forward > 20 and res.steps_back > 20), res
    assert ok >= need


def test_demonstrator_reaches_the_lungs_distal_endpoints():
    from twin.demonstrator import DemonstratorConfig

    with Twin("lung", render=False) as tw:
        for seed in range(4):                      # the task: any endpoint, steering by the view
            assert run_demonstrator_episode(tw, seed=seed).success, seed
        for target in range(len(tw.phantom.targets)):    # one chosen endpoint: the route's centerline
            res = run_demonstrator_episode(tw, seed=target, options={"target": target},
                                           demonstrator_cfg=DemonstratorConfig(steering="centerline"))
            assert res.target == target
            assert res.success, res


def _actions(phantom, seed, steering, retract=True):
    from twin.demonstrator import DemonstratorConfig

    acts = []
    with Twin(phantom, render=False) as tw:
        res = run_demonstrator_episode(tw, seed=seed, retract=retract, demonstrator_cfg=DemonstratorConfig(
            steering=steering), on_step=lambda obs, mode, status: acts.append(obs.action.copy()))
    return res, np.array(acts)


def test_lumen_steering_is_proportional_and_never_at_the_motor_limit():
    res, lumen = _actions("colon", 1, "lumen")
    old_res, old = _actions("colon", 1, "centerline")
    assert res.success and old_res.success
    at_limit = lambda a: np.mean(np.abs(a[:, 1:]).max(axis=1) >= 0.99 * 150)    # noqa: E731
    assert at_limit(lumen) == 0.0 and at_limit(old) > 0.3           # the first demonstrator bends bang-bang
    jerk = lambda a: np.abs(np.diff(a[:, 1:], axis=0)).mean()       # noqa: E731
    assert jerk(lumen) < 0.6 * jerk(old)                            # measured 17.8 against 34.9 units/step


def _retract_from_a_flexure(cfg):
    """40 steps of urgent retraction from a bent tip in a colon flexure: (bend at the
    switch, depth at the switch, the bends, the actions, the final depth)."""
    from twin.demonstrator import Demonstrator
    from twin.mode import Mode

    with Twin("colon", render=False) as tw:
        obs = tw.reset(seed=2)
        d = Demonstrator.for_twin(tw, cfg)
        while np.hypot(*obs.bend_deg) < 40.0 and obs.step < 400:      # into a flexure, tip bent
            obs = tw.step(d.act(obs, Mode.ADVANCE))
        bend0, depth0 = np.hypot(*obs.bend_deg), obs.depth_mm
        d.reset()
        bends, actions = [], []
        for _ in range(40):
            actions.append(d.act(obs, Mode.RETRACT))
            obs = tw.step(actions[-1])
            bends.append(np.hypot(*obs.bend_deg))
    return bend0, depth0, np.array(bends), np.array(actions), obs.depth_mm


def _bend_over_pull(actions):
    """Per step: the bend command's share of its full scale over the axial command's share of its own."""
    from teleop.sessions.schema import ACTION_SCALE

    return np.abs(actions[:, 1:]).max(axis=1) / ACTION_SCALE[1] / (actions[:, 0] / ACTION_SCALE[0])


def test_urgent_retraction_straightens_the_tip_while_pulling_back_at_full_speed():
    from twin.demonstrator import DemonstratorConfig

    cfg = DemonstratorConfig()
    bend0, depth0, bends, actions, depth = _retract_from_a_flexure(cfg)
    assert bend0 >= 40.0
    assert depth < depth0 - 60.0                             # pulled back more than 6 cm
    assert bends[-1] < 0.5 * bend0 and bends.max() <= bend0 + 2.0
    assert np.all(actions[:, 0] == cfg.retract_units)        # never slower, however bent
    # bending never outweighs the pull (the hand-off report's bending-active test), with a
    # margin a policy's samples do not cross: at most 0.8 of it, where the earlier 2.5-degree
    # cap tied with it on most steps
    assert _bend_over_pull(actions).max() <= 0.8 + 1e-9
    _, _, _, tied, _ = _retract_from_a_flexure(DemonstratorConfig(straighten_max_deg=2.5))
    assert _bend_over_pull(tied).max() == pytest.approx(1.0)
    # the earlier demonstrator, still selectable: slower while bent over 30 degrees
    _, _, _, slow, slow_depth = _retract_from_a_flexure(DemonstratorConfig(retract_min_speed=0.3))
    assert slow[0, 0] < cfg.retract_units and slow_depth > depth
    with pytest.raises(TwinError, match="--retract-min-speed must be in"):
        DemonstratorConfig(retract_min_speed=0.0)
    with pytest.raises(TwinError, match="--straighten-max-deg must be > 0"):
        DemonstratorConfig(straighten_max_deg=0.0)


def test_back_offs_are_reported_once_each_with_their_reason():
    from dataclasses import replace

    from twin.demonstrator import CONTACT, NO_VIEW, Demonstrator
    from twin.lumen_view import LumenSighting
    from twin.mode import Mode

    with Twin("colon", render=False) as tw:
        obs = tw.reset(seed=0)
        view = {"visible": True}
        sight = lambda toward=None: LumenSighting(np.zeros(2), tw.tip_pose()[1][:, 2], 100.0,  # noqa: E731
                                                  view["visible"])
        d = Demonstrator([tw.paths[0]], tw.cfg.scope, tw.start_s, view=sight)
        pressing = replace(obs, tip_contact_force_n=2.5)     # over the 2 N ease-off
        assert d.act(pressing, Mode.ADVANCE)[0] > 0 and d.pop_backoffs() == [CONTACT]    # eases off
        d.act(pressing, Mode.ADVANCE)
        assert d.pop_backoffs() == []                        # still the same contact: not reported again
        assert d.act(obs, Mode.ADVANCE)[0] < 0               # contact gone: advances
        view["visible"] = False
        assert d.act(obs, Mode.ADVANCE)[0] > 0 and d.pop_backoffs() == [NO_VIEW]
