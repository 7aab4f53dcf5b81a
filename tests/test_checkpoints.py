"""Every shipped checkpoint loads through the one policy interface, plans a chunk in its
units, and carries a model card naming it."""

from pathlib import Path

import numpy as np
import pytest

from endolift.policies import load_policy

CHECKPOINTS = sorted(p for p in (Path(__file__).parents[1] / "endolift" / "checkpoints").iterdir() if p.is_dir())


@pytest.mark.parametrize("folder", CHECKPOINTS, ids=lambda p: p.name)
def test_shipped_checkpoint_plans_and_has_a_card(folder):
    card = (folder / "README.md").read_text()
    assert card.startswith("---\n") and f"# {folder.name}" in card
    policy = load_policy(folder)
    inputs = policy.inputs
    rgb = np.random.default_rng(0).integers(0, 256, (2, 480, 480, 3), dtype=np.uint8)
    kwargs = {"proprio": np.zeros(6) if inputs.proprio else None, "route": [0.0, 0.0, 1.0] if inputs.route else None}
    a = policy.predict(rgb, ["forward navigation", "urgent retraction"], [0.0, 0.0, 0.0], seed=3, **kwargs)
    b = policy.predict(rgb, ["forward navigation", "urgent retraction"], [0.0, 0.0, 0.0], seed=3, **kwargs)
    motor = np.asarray(a.motor)
    assert motor.shape == (2, inputs.horizon, 3) and np.isfinite(motor).all()
    np.testing.assert_array_equal(motor, np.asarray(b.motor))          # a fixed seed plans the same chunk
    assert (np.abs(motor) <= np.asarray(inputs.action_scale) * 1.5).all()
