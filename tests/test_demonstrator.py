"""The scripted demonstrator reaches the target and returns to the start in every phantom."""

import pytest

from twin.episode import run_demonstrator_episode
from twin.sim import Twin


@pytest.mark.parametrize("phantom,seed", [("colon", 0), ("colon", 3), ("colon", 6), ("stomach", 0), ("stomach", 4)])
def test_demonstrator_advances_to_target_and_retracts_to_start(phantom, seed):
    with Twin(phantom, render=False) as tw:
        res = run_demonstrator_episode(tw, seed=seed, max_steps=1500)
    assert res.reached_target, res
    assert res.returned_to_start, res
    assert res.steps_forward > 20 and res.steps_back > 20


def test_demonstrator_reaches_every_distal_endpoint_of_the_lung():
    with Twin("lung", render=False) as tw:
        for target in range(len(tw.phantom.targets)):
            res = run_demonstrator_episode(tw, seed=target, options={"target": target})
            assert res.target == target
            assert res.success, res
