"""The tube follows a curved lumen instead of passing through its walls; the walls
yield more under a harder push; contact force is reported."""

import numpy as np

from twin.demonstrator import Demonstrator
from twin.mode import Mode


def test_tube_follows_the_curved_colon_without_leaving_the_lumen(colon_twin):
    tw = colon_twin
    obs = tw.reset(seed=0)
    path = tw.paths[tw.target]
    ex = Demonstrator.for_twin(tw)
    worst_out, max_s = 0.0, 0.0
    for k in range(220):
        obs = tw.step(ex.act(obs, Mode.ADVANCE), render=False)
        if k % 5 == 0:
            for p in tw.link_positions():
                s, d = path.project(p)
                if s <= 0.0:          # still in the feeding unit's guide, outside the body
                    continue
                # every inserted link stays inside the wall (base radius plus indentation)
                worst_out = max(worst_out, d - path.radius_at(s))
        max_s = max(max_s, path.project(obs.tip_pos_m)[0])
    # the tip went round the sigmoid flexures (the path turns by > 180 degrees in all) ...
    ts = np.array([path.tangent_at(s) for s in np.arange(0.0, max_s, 0.005)])
    turning = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", ts[1:], ts[:-1]), -1, 1))).sum()
    assert max_s > 0.25
    assert turning > 180
    # ... and no part of the tube went through the wall
    assert worst_out < 1.5e-3


def test_wall_yield_grows_with_push(colon_twin):
    tw = colon_twin
    tw.reset(seed=0)
    forces = [0.1, 0.3, 0.6, 1.0]
    indents = [tw.probe_wall(f) for f in forces]
    assert all(b > a for a, b in zip(indents, indents[1:]))
    k = tw.cfg.wall.stiffness_n_per_m
    for f, mm in zip(forces, indents):
        # compliant contact: indentation of the order of F / k
        assert 0.4 * f / k * 1e3 < mm < 1.5 * f / k * 1e3


def test_contact_force_is_zero_in_free_space_and_positive_against_the_wall(colon_twin):
    tw = colon_twin
    obs = tw.reset(seed=0, options={"depth_mm": 0.0, "bend_deg": (0.0, 0.0)})
    obs = tw.step([0.0, 0.0, 0.0], render=False)
    assert obs.contact_force_n == 0.0 and obs.wall_indent_mm == 0.0
    for _ in range(40):   # bend hard up in the narrow rectum: the tip presses on the wall
        obs = tw.step([0.0, 150.0, 0.0], render=False)
    assert obs.tip_contact_force_n > 0.0
    assert obs.contact_force_n >= obs.tip_contact_force_n
    assert obs.wall_indent_mm > 0.0
