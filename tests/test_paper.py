"""`endolift-twin paper` at its smallest: two methods (the shipped EndoLIFT and the keyword
router in front of it), one closed-loop trial per cell in the colon, the offline figures on
four short recorded episodes; the page opened in headless Chromium."""

import json

import numpy as np
import pytest

from endolift.cli import main
from endolift.evaluation import paper_values as P
from endolift.policy import SHIPPED

pytestmark = pytest.mark.slow


def test_a_tiny_paper_run_writes_every_table_beside_the_papers_values(train_data, tmp_path, capsys):
    import cv2

    out = tmp_path / "paper"
    argv = ["paper", "--out", str(out), "--method", f"EndoLIFT={SHIPPED}",
            "--method", f"{P.KEYWORD}=endolift.baselines.routers:KeywordRouter={SHIPPED}",
            "--data", str(train_data), "--phantoms", "colon", "--trials", "1", "--ablate-frames", "",
            "--handoff", "", "--bootstrap", "20", "--swap-frames", "8", "--pool-per-mode", "4", "--quiet",
            "--screenshot", "--nice", "0"]        # in-process: a lowered priority would outlive the test
    assert main(argv) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    md = (out / "paper.md").read_text()
    rep = json.loads((out / "paper.json").read_text())
    # offline: both methods, each number with the paper's beside it
    assert set(rep["offline"]) == {"EndoLIFT", P.KEYWORD}
    assert "(0.565 [0.534, 0.668])" in md and "(3.484 [3.234, 5.503])" in md       # directional, swap
    assert "router intent accuracy 54.5 % (paper 54.5)" in md
    assert rep["offline"][P.KEYWORD]["router_intent_accuracy"]["all_unseen"] == pytest.approx(24 / 44)
    # closed loop: the router has no closed-loop row in the paper, so none here
    cl = rep["closed_loop"]
    assert set(cl["overall"]) == {"EndoLIFT"} and [c["trials"] for c in cl["cells"]] == [1, 1]
    assert "(paper 10/10)" in md and "Nav.-colon" in md
    for name in ("chunks", "modeflag", "closed_loop", "validation_graph"):
        img = cv2.imread(summary["figures"][name])
        assert img is not None and img.std() > 5
    # the page as a person opens it: tables drawn, the figures loaded beside it
    shot = cv2.imread(summary["screenshot"])
    white = (shot > 245).all(axis=2).mean()
    assert 0.5 < white < 0.98
    blue = np.abs(shot.astype(int) - (180, 119, 31)).max(axis=2) < 30     # matplotlib's tab:blue, BGR
    assert blue.sum() > 300
    assert set(rep["wall_s"]) == {"test_data", "offline", "closed_loop"}


def test_a_bad_method_is_one_line_that_names_it(tmp_path, capsys):
    assert main(["paper", "--out", str(tmp_path), "--method", "EndoLIFT"]) == 2
    assert capsys.readouterr().err.strip() == "error: --method 'EndoLIFT': give LABEL=SPEC (a policy folder or module:Class)"
    assert main(["paper", "--out", str(tmp_path), "--method", f"EndoLIFT={SHIPPED}", "--handoff", "no-VTL"]) == 2
    assert "'no-VTL' is not one of the methods (EndoLIFT)" in capsys.readouterr().err
