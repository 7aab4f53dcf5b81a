"""Distillation (dummy preset): the teacher's labels are its own chunks for the stored
draws, each frame under both modes; the student keeps the teacher's backbone, has the
smaller expert, loads as a policy and comes closer to the teacher's chunks as it trains."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from endolift.policy import Policy
from endolift.policy.checkpoint import load_policy_model, save_policy
from endolift.policy.config import preset
from endolift.policy.model import EndoLIFT
from endolift.training.distill import (DistillConfig, labelled_view, chunk_error, distill, label_frames,
                                       student_of)
from sessions import TRIGGERED, plan, record_short
from teleop.instructions import CANONICAL

pytestmark = pytest.mark.training


@pytest.fixture(scope="module")
def data(colon_twin, tmp_path_factory):
    d = tmp_path_factory.mktemp("distill_data")
    record_short(colon_twin, d / "s.h5", [plan(0, 1), plan(1, 2, TRIGGERED, trigger_fraction=0.02),
                                         plan(2, 3), plan(3, 4), plan(4, 5)], max_steps=30)
    return d


@pytest.fixture(scope="module")
def teacher(tmp_path_factory):
    torch.manual_seed(0)
    m = EndoLIFT(preset("dummy"))
    with torch.no_grad():
        for p in m.expert.parameters():
            p.add_(0.2 * torch.randn_like(p))      # zero-initialized modulation: give it a field to copy
    return save_policy(m, tmp_path_factory.mktemp("teacher") / "policy", {"command": "test teacher"})


def _cfg(teacher, data, out, **kw):
    base = dict(teacher=str(teacher), data=(str(data),), out=str(out), width=16, depth=1, heads=2, frames=32,
                steps=300, batch_size=16, lr=3e-3, warmup_steps=10, label_batch=16, val_frames=12, val_every=100)
    return DistillConfig(**{**base, **kw})


def test_labels_are_the_teachers_chunks_for_their_draws_under_both_modes(teacher, data, tmp_path):
    cfg = _cfg(teacher, data, tmp_path, frames=6, paraphrase_fraction=0.5, mirror=False)
    model = load_policy_model(teacher)[0]
    view = labelled_view(cfg, model.cfg)
    items = label_frames(model, view, cfg, cfg.frames, cfg.seed, progress=False)
    assert len(items) == 12
    assert [it["retract"] for it in items] == [False, True] * 6
    assert any(it["instruction"] not in CANONICAL for it in items)          # paraphrases among them
    assert [it["frame"] for it in items[::2]] == [it["frame"] for it in items[1::2]]      # each frame twice
    for it in items:
        sample = view[it["frame"]]
        assert torch.equal(sample["state"].float(), it["state"])
        chunk = model.sample_actions(sample["image"][None], [it["instruction"]], it["state"][None],
                                     noise=(it["x1"][None], it["z"][None]))
        assert torch.allclose(chunk[0], it["chunk"], atol=1e-5)


def test_the_student_keeps_the_backbone_and_learns_the_teachers_chunks(teacher, data, tmp_path):
    cfg = _cfg(teacher, data, tmp_path)
    report = distill(cfg, progress=False)
    student = Policy.load(report["policy"])
    t = load_policy_model(teacher)[0]
    assert student.cfg.expert.width == 16 and student.cfg.expert.depth == 1
    assert report["expert_parameters"]["student"] < report["expert_parameters"]["teacher"]
    s_state = student.model.backbone.state_dict()
    t_merged = Policy(t).model.backbone.state_dict()          # Policy merges LoRA into the base weights
    assert all(torch.equal(s_state[k], t_merged[k]) for k in s_state)
    # against an untrained student on the same held-out episodes' items (the labelling is the seed's draw)
    m = load_policy_model(teacher)[0]
    valid = label_frames(m, labelled_view(cfg, m.cfg, "valid"), cfg, cfg.val_frames, cfg.seed + 1, progress=False)
    untrained = chunk_error(student_of(m, cfg).eval(), valid)
    trained = chunk_error(load_policy_model(report["policy"])[0], valid)
    assert trained == report["validation"]
    assert all(a < b for a, b in zip(trained["executed_rms"], untrained["executed_rms"])), (trained, untrained)
    assert np.mean(trained["executed_rms"]) < 0.7 * np.mean(untrained["executed_rms"]), (trained, untrained)
    assert report["validation"]["items"] == len(valid) == report["labelled_items"]["valid"] > 0
    assert report["labelled_items"]["train"] == 2 * cfg.frames
    assert (tmp_path / "metrics.png").stat().st_size > 0
    assert len((tmp_path / "metrics.csv").read_text().splitlines()) == 1 + cfg.steps
    chunk = student.predict(torch.zeros(64, 64, 3, dtype=torch.uint8).numpy(), "urgent retraction", [0, 0, 0])
    assert chunk.motor.shape == (32, 3)


@pytest.mark.parametrize("flags, message", [(["--width", "30", "--heads", "4"], "multiple of the heads"),
                                            (["--data", "{tmp}/empty"], "no session files"),
                                            (["--data", "{tmp}/missing"], "does not exist")])
def test_cli_refuses_bad_settings_in_one_line(teacher, data, tmp_path, flags, message):
    (tmp_path / "empty").mkdir()
    flags = [f.format(tmp=tmp_path) for f in flags]
    args = ["--teacher", str(teacher), "--out", str(tmp_path / "o"), *flags]
    if "--data" not in flags:
        args += ["--data", str(data)]
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "distill", *args, "--quiet"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and message in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert not (tmp_path / "o").exists()


def test_a_modeflag_teacher_is_refused_in_one_line(data, tmp_path):
    from endolift.errors import PolicyError

    folder = save_policy(EndoLIFT(preset("dummy", "modeflag")), tmp_path / "mf", {"command": "test"})
    with pytest.raises(PolicyError, match="^distill: a modeflag teacher takes its mode as a bit"):
        distill(_cfg(folder, data, tmp_path / "o"), progress=False)
    assert not (tmp_path / "o").exists()
