"""The scripted expert reaches the target and returns to the start in every phantom."""

import pytest

from twin.episode import run_expert_episode
from twin.sim import Twin


@pytest.mark.parametrize("phantom,seed", [("colon", 0), ("colon", 3), ("lung", 0), ("lung", 9), ("stomach", 0)])
def test_expert_advances_to_target_and_retracts_to_start(phantom, seed):
    with Twin(phantom, render=False) as tw:
        res = run_expert_episode(tw, seed=seed, max_steps=1500)
    assert res.reached_target, res
    assert res.returned_to_start, res
    assert res.steps_forward > 20 and res.steps_back > 20
