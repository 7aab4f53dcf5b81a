"""Task checks: success regions, stuck detection and wrong-direction counting."""

import numpy as np

from twin.config import TaskConfig
from twin.phantoms import build_phantom
from twin.tasks import Mode, TaskMonitor, axial_class


def test_axial_classes_follow_the_sign_convention():
    assert axial_class(-10.0, 2.0) == "advance"
    assert axial_class(10.0, 2.0) == "retract"
    assert axial_class(1.0, 2.0) == "hold"


def test_wrong_direction_steps_are_counted_per_mode():
    ph = build_phantom("colon")
    mon = TaskMonitor(ph, 0)
    p = ph.start.center
    for a in (-20, -20, 15, 0, 30):
        mon.update(p, a, Mode.ADVANCE)
    assert mon.wrong_direction_steps == 2
    mon.update(p, -20, Mode.RETRACT)
    assert mon.wrong_direction_steps == 3


def test_stuck_is_flagged_when_pushing_without_progress():
    ph = build_phantom("colon")
    cfg = TaskConfig(stuck_window_steps=10)
    mon = TaskMonitor(ph, 0, cfg)
    path = ph.path_to(0)
    p = path.point_at(0.1)
    status = [mon.update(p, -50.0, Mode.ADVANCE) for _ in range(10)]
    assert not status[0].stuck and status[-1].stuck
    mon2 = TaskMonitor(ph, 0, cfg)
    moving = [mon2.update(path.point_at(0.1 + 0.002 * k), -50.0, Mode.ADVANCE) for k in range(10)]
    assert not any(s.stuck for s in moving)
    # there and back within one window is no progress, but a switch of direction restarts it
    mon3 = TaskMonitor(ph, 0, cfg)
    there = [mon3.update(path.point_at(0.1 + 0.002 * k), -50.0, Mode.ADVANCE) for k in range(5)]
    back = [mon3.update(path.point_at(0.108 - 0.002 * k), 50.0, Mode.RETRACT) for k in range(5)]
    assert not any(s.stuck for s in there + back)
    back += [mon3.update(path.point_at(0.1), 50.0, Mode.RETRACT) for _ in range(10)]
    assert back[-1].stuck


def test_success_regions():
    ph = build_phantom("lung")
    for k, t in enumerate(ph.targets):
        mon = TaskMonitor(ph, k)
        assert mon.update(t.center, 0.0, Mode.ADVANCE).at_target
        assert not mon.update(ph.start.center, 0.0, Mode.RETRACT).at_target
        assert mon.update(ph.start.center, 0.0, Mode.RETRACT).at_start
    # reaching another branch's end is not success for this target, but it is for the
    # phantom's navigation task (any distal endpoint, the paper's lung protocol)
    assert not TaskMonitor(ph, 0).update(ph.targets[-1].center, 0.0, Mode.ADVANCE).at_target
    assert TaskMonitor(ph).update(ph.targets[-1].center, 0.0, Mode.ADVANCE).at_target


def test_twin_config_round_trips_through_json_and_rejects_unknown_keys():
    import json

    import pytest

    from twin.config import TwinConfig

    cfg = TwinConfig()
    assert TwinConfig.from_dict(json.loads(cfg.to_json())) == cfg
    with pytest.raises(ValueError, match="unknown ScopeConfig keys"):
        TwinConfig.from_dict({"scope": {"outer_diameter": 5.0}})


def test_retracted_needs_a_way_in_and_counts_a_bent_tip_behind_the_start():
    ph = build_phantom("colon")
    mon = TaskMonitor(ph, 0)
    path = mon.path
    s0, _ = path.project(ph.start.center)
    assert not mon.update(ph.start.center, 0.0, Mode.RETRACT).retracted        # never left the start region
    assert not mon.update(path.point_at(s0 + 0.08), -40.0, Mode.ADVANCE).retracted
    # back at the start's extent but 15 mm off the centreline (a bent tip against the wall)
    p = path.point_at(s0) + np.array([0.0, 0.015, 0.0])
    st = mon.update(p, 40.0, Mode.RETRACT)
    assert st.retracted and not st.at_start
