"""DAgger end to end on a tiny policy: one round rolls the policy out through the
runtime and the supervisor with beta-mixing, every visited step carries the
demonstrator's label, which equals the demonstrator's action at the restored state;
the round fine-tunes on the demonstrations plus the round, and an interrupted run
resumes without recording its rollouts again."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from endolift.policy.checkpoint import save_policy
from endolift.policy.config import preset
from endolift.policy.model import EndoLIFT
from endolift.runtime.episode import EpisodeLimits
from endolift.training.dagger import DaggerConfig, plan_rollouts, run_dagger, success_curves
from sessions import TRIGGERED, plan, record_short
from teleop.sessions.reader import SessionReader
from twin.demonstrator import demonstrator_label
from twin.tasks import Mode


@pytest.fixture(scope="module")
def run(colon_twin, tmp_path_factory):
    root = tmp_path_factory.mktemp("dagger")
    (root / "demos").mkdir()
    record_short(colon_twin, root / "demos" / "d.h5", [plan(0, 1), plan(1, 2, TRIGGERED, trigger_fraction=0.02)],
                 max_steps=20)
    init = save_policy(EndoLIFT(preset("dummy")), root / "init", {"steps": 0})
    cfg = DaggerConfig(data=(str(root / "demos"),), out=str(root / "run"), rounds=1, episodes_per_round=2,
                       beta0=0.5, workers=1, finetune_steps=3, batch_size=4,
                       limits=EpisodeLimits(nav_max_s=1.5, trigger_max_s=0.5, retract_max_s=1.0))
    return cfg, init, run_dagger(cfg, str(init), progress=False)


def test_a_round_records_labelled_mixed_rollouts_and_fine_tunes(run):
    cfg, init, summary = run
    (info,) = summary["rounds"]
    assert info["round"] == 1 and info["beta"] == 0.5 and info["rollouts"] == 2
    files = sorted((Path(cfg.out) / "round_01" / "sessions").glob("*.h5"))
    assert len(files) == 2                             # one session per rollout
    src, kinds = set(), set()
    for f in files:
        with SessionReader(f) as r:
            assert r.complete and r.has_frames and r.num_episodes == 1
            label = r.column("label")
            assert label.shape == (r.num_steps, 3) and np.all(np.isfinite(label))
            src |= set(r.column("source"))
            kinds |= {e["data"]["kind"] for e in r.events() if e["kind"] == "episode_start"}
    assert {"policy", "expert"} <= src                 # beta 0.5: both acted
    assert kinds == {"dagger_navigation", "dagger_retraction"}
    policy = Path(info["policy"])
    assert (policy / "model.pt").exists() and json.loads((policy / "metadata.json").read_text())["steps"] == 3
    assert [p.mode for p in plan_rollouts(cfg, 1)] == ["retraction", "navigation"]


def test_labels_are_the_demonstrators_action_at_the_restored_state(run, colon_twin):
    cfg, _, _ = run
    tw = colon_twin
    for path in sorted((Path(cfg.out) / "round_01" / "sessions").glob("*.h5")):
        with SessionReader(path) as r:
            ep = r.episode(0)
        st = ep.steps
        for k in (0, 3, ep.length - 1):
            state = ep.initial_state if k == 0 else st["state"][k - 1]
            obs = tw.set_state(state, step=k)
            got = demonstrator_label(tw, obs, Mode(st["mode"][k]), cfg.demonstrator)
            assert np.allclose(got, st["label"][k], atol=1e-6), (path.name, k, got, st["label"][k])


def test_an_interrupted_run_resumes_without_new_rollouts(run):
    cfg, init, summary = run
    rd = Path(cfg.out) / "round_01"
    before = {p.name: p.stat().st_mtime_ns for p in (rd / "sessions").glob("*.h5")}
    (rd / "done.json").unlink()                       # killed during fine-tuning: the last checkpoint stays
    shutil.rmtree(rd / "train" / "policy")
    again = run_dagger(cfg, str(init), progress=False)
    assert {p.name: p.stat().st_mtime_ns for p in (rd / "sessions").glob("*.h5")} == before
    assert (rd / "train" / "policy" / "model.pt").exists() and again["rounds"][0]["rollouts"] == 2
    assert run_dagger(cfg, str(init), progress=False)["rounds"] == again["rounds"]     # a finished run: nothing to do


def test_an_evaluator_gives_round_zero_and_the_success_curve(run):
    cfg, init, _ = run
    calls = []

    def evaluate(policy, folder):
        calls.append((policy, folder.name))
        return {"navigation-colon": 0.3 if folder.name == "round_00" else 0.7, "wall_s": 12.0}

    summary = run_dagger(cfg, str(init), evaluate, progress=False)
    assert calls == [(str(init), "round_00")]          # round 1 was finished before: not evaluated again
    assert summary["rounds"][0] == {"round": 0, "beta": 1.0, "policy": str(init),
                                    "evaluation": {"navigation-colon": 0.3, "wall_s": 12.0}}
    assert Path(summary["plot"]).stat().st_size > 0
    rounds = summary["rounds"] + [{"round": 2, "evaluation": {"navigation-colon": 0.7, "wall_s": 9.0}}]
    assert success_curves(rounds) == {"navigation-colon": ([0, 2], [30.0, 70.0])}
