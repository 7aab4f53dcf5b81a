"""Closed-loop evaluation: exact statistics against the paper's own numbers, the
0.5-s transition states, the trial plan, and a small paired run of the shipped policy
against itself with its report, sessions and graph."""

import json
from collections import Counter

import cv2
import numpy as np
import pytest

from endolift.evaluation.closed_loop import ClosedLoopConfig, format_tables, plan_trials, run_closed_loop
from twin.protocol import EpisodeLimits
from endolift.policy import SHIPPED
from endolift.stats import clopper_pearson, fisher_exact, rate_cell
from endolift.evaluation.transition_graph import graph_figure, session_states, window_state


def test_clopper_pearson_and_fisher_match_the_paper():
    assert rate_cell(10, 10) == "100 [69.2, 100]"
    assert rate_cell(4, 10) == "40 [12.2, 73.8]"
    assert rate_cell(14, 20) == "70 [45.7, 88.1]"
    assert rate_cell(40, 40) == "100 [91.2, 100]"
    assert clopper_pearson(0, 10)[1] == pytest.approx(0.3085, abs=1e-4)
    assert fisher_exact(10, 10, 4, 10) == pytest.approx(0.0108, abs=1e-4)
    assert fisher_exact(20, 20, 8, 20) == pytest.approx(4.51e-5, rel=1e-2)
    assert fisher_exact(40, 40, 28, 40) == pytest.approx(1.85e-4, rel=1e-2)
    with pytest.raises(ValueError):
        clopper_pearson(3, 2)


def test_window_states():
    w = lambda a: window_state(np.tile(np.asarray(a, float), (10, 1)))    # noqa: E731
    assert w([-40, 0, 0]) == "Advance" and w([40, 30, 0]) == "Retract"
    assert w([2, 5, -3]) == "Hold" and w([-20, 120, 0]) == "Up" and w([0, -100, 0]) == "Down"
    assert w([0, 0, -90]) == "Left" and w([10, 0, 90]) == "Right"


def test_trials_are_seeded_and_paired():
    cfg = ClosedLoopConfig(phantoms=("colon", "lung"), trials=3)
    a = plan_trials(cfg, {"a": "A", "b": "B"})
    assert len(a) == 2 * 2 * 2 * 3 and a == plan_trials(cfg, {"a": "A", "b": "B"})
    first, second = a[:12], a[12:]
    assert [(t.phantom, t.mode, t.seed, t.trigger) for t in first] == \
           [(t.phantom, t.mode, t.seed, t.trigger) for t in second]
    assert len({t.seed for t in first}) == 12
    with pytest.raises(Exception, match="--trials must be at least 1"):
        ClosedLoopConfig(trials=0)


def test_a_small_paired_run(tmp_path):
    cfg = ClosedLoopConfig(phantoms=("colon",), trials=1, workers=2,
                           limits=EpisodeLimits(nav_max_s=2.0, trigger_max_s=1.5, retract_max_s=4.0))
    rep = run_closed_loop(cfg, {"a": str(SHIPPED), "b": str(SHIPPED)}, tmp_path, progress=False)
    cells = {(c["policy"], c["mode"]): c for c in rep["cells"]}
    assert set(cells) == {(p, m) for p in "ab" for m in ("navigation", "retraction")}
    assert all(c["trials"] == 1 and c["phantom"] == "colon" for c in cells.values())
    # the same trials with the same policy: the same outcomes, Fisher p = 1
    assert [r["success"] for r in rep["trials"] if r["policy"] == "a"] == \
           [r["success"] for r in rep["trials"] if r["policy"] == "b"]
    assert all(t["p"] == pytest.approx(1.0) for t in rep["fisher"]["tests"])
    # the target region the tip ended in, where a navigation succeeded, and only there
    assert all((r["reached_region"] is not None) == r["success"] for r in rep["trials"] if r["mode"] == "navigation")
    ret = [r for r in rep["trials"] if r["mode"] == "retraction"][0]
    assert ret["triggered_at_step"] is not None and ret["switched_at_step"] > ret["triggered_at_step"]
    states, entries = session_states(ret["session"])
    assert entries and entries[0][0] in ("Monitor", "Speech")
    assert set(states) <= {"Advance", "Retract", "Hold", "Up", "Down", "Left", "Right"}
    img = cv2.imread(rep["transition_graphs"]["a"])
    assert img is not None and img.std() > 5
    assert "Nav-colon" in format_tables(rep) and "Fisher" in format_tables(rep)
    json.dumps(rep)                      # the report is plain JSON


def test_graph_figure_draws_entries(tmp_path):
    counts = Counter({("Advance", "Left"): 5, ("Left", "Advance"): 4, ("Monitor", "Retract"): 2,
                      ("Speech", "Hold"): 1, ("Hold", "Retract"): 1})
    img = cv2.imread(str(graph_figure({"colon": counts, "lung": Counter()}, tmp_path / "g.png")))
    assert img is not None and img.shape[1] > 2 * img.shape[0] * 0.9


@pytest.mark.parametrize("renderer", [None, "pybullet"])
def test_trials_record_their_renderer(tmp_path, renderer):
    """gl by default, PyBullet's with `--renderer pybullet`: the trials' sessions say how their
    frames were made, and so does the report."""
    from teleop.sessions.reader import SessionReader

    chosen = {} if renderer is None else {"renderer": renderer}
    cfg = ClosedLoopConfig(phantoms=("lung",), trials=1, workers=1, **chosen,
                           limits=EpisodeLimits(nav_max_s=1.0, trigger_max_s=1.0, retract_max_s=1.0))
    rep = run_closed_loop(cfg, {"a": str(SHIPPED)}, tmp_path, progress=False)
    drawn = renderer or "gl"
    assert rep["config"]["renderer"] == drawn and f"frames: {drawn} renderer" in format_tables(rep)
    with SessionReader(rep["trials"][0]["session"]) as s:
        camera = s.attrs["twin_config"]["camera"]
        assert (camera["renderer"], camera["frame_latency_steps"], camera["width_px"]) == (drawn, 0, 128)
        assert s.num_steps == 20
