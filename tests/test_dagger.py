"""DAgger end to end on a tiny policy: one round rolls the policy out through the
runtime and the supervisor with beta-mixing, every visited step carries the
demonstrator's labels under its mode and the other one, which equal the demonstrator's
actions at the restored state; `relabel` gives a session recorded without them the same
counterfactual labels by exact replay, and the loader pairs those frames with the other
instruction; the round fine-tunes on the demonstrations plus the round, and an
interrupted run resumes without recording its rollouts again."""

import json
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from endolift.cli import main
from endolift.policy.checkpoint import save_policy
from endolift.policy.config import preset
from endolift.policy.model import EndoLIFT
from twin.protocol import EpisodeLimits
from endolift.training.dagger import DaggerConfig, plan_rollouts, run_dagger, success_curves
from endolift.training.data import LoaderConfig, SessionDataset
from endolift.training.relabel import relabel_file, retraction_labels
from teleop.errors import SessionError
from sessions import TRIGGERED, plan, record_short
from teleop.sessions import schema
from teleop.sessions.reader import SessionReader
from twin.demonstrator import DemonstratorConfig, demonstrator_label
from twin.mode import Mode

pytestmark = pytest.mark.training


@pytest.fixture(scope="module")
def run(colon_twin, tmp_path_factory):
    root = tmp_path_factory.mktemp("dagger")
    (root / "demos").mkdir()
    record_short(colon_twin, root / "demos" / "d.h5", [plan(0, 1), plan(1, 2, TRIGGERED, trigger_fraction=0.02)],
                 max_steps=20)
    init = save_policy(EndoLIFT(preset("dummy")), root / "init", {"steps": 0})
    cfg = DaggerConfig(data=(str(root / "demos"),), out=str(root / "run"), rounds=1, episodes_per_round=2,
                       beta0=0.5, workers=1, finetune_steps=3, batch_size=4, mirror=True, prior_fraction=0.5,
                       paraphrase_fraction=0.5, distractors=True, word_dropout=0.25, color_jitter=True,
                       train_language=True,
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
            assert r.attrs["twin_config"]["camera"]["renderer"] == "gl"          # dagger's default, as record's
            label = r.column("label")
            assert label.shape == (r.num_steps, 3) and np.all(np.isfinite(label))
            src |= set(r.column("source"))
            kinds |= {e["data"]["kind"] for e in r.events() if e["kind"] == "episode_start"}
    assert {"policy", "expert"} <= src                 # beta 0.5: both acted
    assert kinds == {"dagger_navigation", "dagger_retraction"}
    policy = Path(info["policy"])
    assert (policy / "model.pt").exists() and json.loads((policy / "metadata.json").read_text())["steps"] == 3
    tcfg = json.loads((policy / "metadata.json").read_text())["train_config"]
    assert tcfg["mirror"] is True and tcfg["prior_fraction"] == 0.5     # the fine-tune's settings reach train
    assert tcfg["color_jitter"] is True and tcfg["train_language"] is True
    assert tcfg["paraphrase_fraction"] == 0.5 and tcfg["distractors"] is True and tcfg["word_dropout"] == 0.25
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
            mode = Mode(st["mode"][k])
            got = demonstrator_label(tw, obs, mode, cfg.demonstrator)
            assert np.allclose(got, st["label"][k], atol=1e-6), (path.name, k, got, st["label"][k])
            other = demonstrator_label(tw, obs, mode.other, cfg.demonstrator)
            assert np.allclose(other, st["label_other"][k], atol=1e-6), (path.name, k, other, st["label_other"][k])
        advancing = st["mode"] == "advance"
        assert np.all(st["label_other"][advancing, 0] > 0)     # urgent retraction pulls back wherever it is asked


def _round_session(cfg, tmp_path) -> Path:
    src = sorted((Path(cfg.out) / "round_01" / "sessions").glob("*.h5"))[0]
    copy = tmp_path / src.name
    shutil.copy(src, copy)
    return src, copy


def test_relabel_replays_a_session_into_the_same_counterfactual_labels(run, tmp_path):
    cfg, _, _ = run
    src, copy = _round_session(cfg, tmp_path)
    with h5py.File(copy, "a") as f:
        del f["steps/label_other"]
    assert relabel_file(copy, cfg.demonstrator)["labelled"]
    with h5py.File(src, "r") as a, h5py.File(copy, "r") as b:
        assert np.array_equal(a["steps/label_other"][:], b["steps/label_other"][:])
        # relabelling declares label_other (1.2) and never lowers a newer file's version
        assert b.attrs["format_version"] == a.attrs["format_version"] == schema.FORMAT_VERSION
    assert relabel_file(copy, cfg.demonstrator) == {"file": str(copy), "steps": 0, "labelled": False}


def test_relabel_command_labels_a_folder_and_reports_counts(run, tmp_path, capsys):
    cfg, _, _ = run
    _, copy = _round_session(cfg, tmp_path)
    with h5py.File(copy, "a") as f:
        del f["steps/label_other"]
        n = f["steps/action"].shape[0]
    shutil.copy(copy, tmp_path / "second.h5")
    assert main(["relabel", str(tmp_path), "--workers", "1", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out) == {"sessions": 2, "labelled": 2, "steps": 2 * n, "already_labelled": 0}
    assert main(["relabel", "--retraction", "--retract-min-speed", "0.3", str(tmp_path), "--workers", "1",
                 "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["labelled"] == 2
    with SessionReader(copy) as r:
        assert r.attrs["retraction_labels_by"]["retract_min_speed"] == 0.3
    assert main(["relabel", str(tmp_path / "missing")]) == 2
    assert capsys.readouterr().err.strip().startswith("error: session folder")


def test_retraction_relabel_gives_every_retraction_label_to_the_changed_demonstrator(run, colon_twin, tmp_path):
    cfg, _, _ = run
    copy = tmp_path / "d.h5"
    shutil.copy(Path(cfg.data[0]) / "d.h5", copy)        # a demonstration: no steps/label of its own
    with pytest.raises(SessionError, match="no counterfactual labels yet"):
        retraction_labels(copy)
    relabel_file(copy, cfg.demonstrator)
    with SessionReader(copy) as r:
        before = {k: r.column(k) for k in ("action", "label_other", "mode")}
    slow = DemonstratorConfig(retract_min_speed=0.3)     # the earlier demonstrator's retraction
    assert retraction_labels(copy, slow)["labelled"]
    assert retraction_labels(copy, slow)["labelled"] is False        # already labelled by it
    with SessionReader(copy) as r:
        ep = r.episode(1)                                   # the triggered one
        label, other, action = r.column("label"), r.column("label_other"), r.column("action")
        assert r.attrs["retraction_labels_by"]["retract_min_speed"] == 0.3
    retracting = before["mode"] == "retract"
    assert retracting.any() and (~retracting).any()
    assert np.array_equal(action, before["action"])                    # the recording stays
    assert np.array_equal(label[~retracting], action[~retracting])     # advancing: the recorded action
    assert np.array_equal(other[retracting], before["label_other"][retracting])   # advance labels stay
    for k in range(ep.length):
        state = ep.initial_state if k == 0 else ep.steps["state"][k - 1]
        obs = colon_twin.set_state(state, step=k)
        want = demonstrator_label(colon_twin, obs, Mode.RETRACT, slow)
        got = label[ep.start + k] if ep.steps["mode"][k] == "retract" else other[ep.start + k]
        assert np.allclose(got, want, atol=1e-6), (k, got, want)


def test_relabel_refuses_a_session_that_does_not_replay_and_writes_nothing(run, tmp_path):
    cfg, _, _ = run
    _, copy = _round_session(cfg, tmp_path)
    with h5py.File(copy, "a") as f:
        del f["steps/label_other"]
        f["steps/tip_pos"][2] += 0.001
    with pytest.raises(SessionError, match="does not replay exactly .* step 2"):
        relabel_file(copy, cfg.demonstrator)
    with h5py.File(copy, "r") as f:
        assert "steps/label_other" not in f


def test_counterfactual_samples_pair_each_frame_with_the_other_instruction(run):
    cfg, _, _ = run
    folder = Path(cfg.out) / "round_01" / "sessions"
    plain = SessionDataset(folder, "all", LoaderConfig(horizon=16, image_size=32))
    both = SessionDataset(folder, "all", LoaderConfig(horizon=16, image_size=32, counterfactual=True,
                                                      counterfactual_steps=4))
    assert len(both) == 2 * len(plain)
    for i in (0, 5, len(plain) - 1):
        a, b = plain[i], both[len(plain) + i]
        assert torch.equal(a["image"], b["image"]) and torch.equal(a["state"], b["state"])
        assert {a["instruction"], b["instruction"]} >= {"urgent retraction"} and a["instruction"] != b["instruction"]
        e, t = plain.locate(i)
        with SessionReader(plain.episodes[e].file) as r:
            other = r.episode(plain.episodes[e].episode).steps["label_other"]
        n = int(b["action_mask"].sum())
        assert 1 <= n <= 4 and not b["action_mask"][4:].any()
        assert np.allclose(b["actions"][:n].numpy(), np.clip(other[t:t + n] / (60.0, 150.0, 150.0), -1, 1), atol=1e-6)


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


def test_a_bad_setting_is_refused_before_any_rollout(tmp_path):
    from endolift.errors import PolicyError

    with pytest.raises(PolicyError, match="--prior-fraction must be between 0 and 1, got 1.5"):
        DaggerConfig(data=(str(tmp_path),), out=str(tmp_path / "run"), prior_fraction=1.5)
    with pytest.raises(PolicyError, match="--paraphrase-fraction must be between 0 and 1, got -0.1"):
        DaggerConfig(data=(str(tmp_path),), out=str(tmp_path / "run"), paraphrase_fraction=-0.1)
    with pytest.raises(PolicyError, match="--rounds and --episodes-per-round must be at least 1"):
        DaggerConfig(data=(str(tmp_path),), out=str(tmp_path / "run"), rounds=0)
    assert not (tmp_path / "run").exists()


def test_with_label_memory_a_stuck_policy_is_labelled_with_the_demonstrators_back_off(run, colon_twin):
    """A policy that stays where it is: the fresh demonstrator labels every step "advance";
    the one following the rollout sees no progress for `stuck_steps` and labels its back-off."""
    from endolift.policy import Policy
    from endolift.runtime.policy_runtime import LOCKSTEP, PolicyRuntime, RuntimeConfig
    from endolift.training.dagger import MixedControl
    from teleop.devices.base import ControlContext
    from teleop.instructions import FORWARD_NAVIGATION

    _, init, _ = run
    dcfg = DemonstratorConfig()
    runtime = PolicyRuntime(Policy.load(init), RuntimeConfig(inference=LOCKSTEP, torch_threads=None))
    obs = colon_twin.reset(seed=0)
    memory, fresh = [], []
    with MixedControl(runtime, 0.0, 0, dcfg, label_memory=True) as device:
        device.start_episode(colon_twin)
        for _ in range(dcfg.stuck_steps + 3):
            out = device.get_action(ControlContext(obs, Mode.ADVANCE, FORWARD_NAVIGATION, colon_twin))
            memory.append(out.label[0])
            fresh.append(demonstrator_label(colon_twin, obs, Mode.ADVANCE, dcfg)[0])
            obs = colon_twin.step([0.0, 0.0, 0.0])            # the scope does not move
    memory, fresh = np.array(memory), np.array(fresh)
    assert np.all(fresh < 0)                                  # no history: advance, every step
    assert np.all(memory[:dcfg.stuck_steps] < 0)              # following: advance while progress may come ...
    assert np.all(memory[dcfg.stuck_steps + 1:] == dcfg.backoff_units)   # ... then the no-progress back-off


@pytest.mark.slow
def test_rollouts_under_a_moving_wall_are_labelled_at_the_phase_the_policy_saw(run, tmp_path):
    """Two rollout processes in the breathing lung (each starts its twin's render process);
    every label is the demonstrator's at the restored state and the restored phase (the
    episode's reset draws the phase, the step number advances it)."""
    from dataclasses import replace

    from twin.config import TwinConfig, with_wall
    from twin.sim import Twin

    cfg, init, _ = run
    # the demonstrator drives (beta 1) for 4 s, deep enough for the breath to carry the tip
    moving = DaggerConfig(**{**cfg.__dict__, "out": str(tmp_path / "run"), "phantom": "lung", "motion": "breathing",
                             "workers": 2, "beta0": 1.0, "limits": replace(cfg.limits, nav_max_s=4.0)})
    run_dagger(moving, str(init), progress=False)
    paths = sorted((tmp_path / "run" / "round_01" / "sessions").glob("*.h5"))
    assert len(paths) == 2
    breathing = with_wall(TwinConfig(), "breathing")
    breath_s = 60.0 / breathing.tissue.motion.breaths_per_min
    with Twin("lung", breathing, render=False) as tw:
        for path in paths:
            with SessionReader(path) as r:
                assert r.attrs["twin_config"]["tissue"]["motion"]["kind"] == "breathing"
                ep = r.episode(0)
            st = ep.steps
            rest, last = ep.rest_positions(), ep.length - 1
            tw.reset(seed=ep.seed, options=ep.reset_options)
            t0 = tw.motion_t0_s
            for k in (0, ep.length // 2, last):
                obs = tw.set_state(ep.initial_state if k == 0 else st["state"][k - 1], step=k)
                assert np.allclose(obs.tip_rest_m, rest[k], atol=1e-6)
                assert np.allclose(demonstrator_label(tw, obs, Mode(st["mode"][k]), cfg.demonstrator),
                                   st["label"][k], atol=1e-6), (path.name, k)
            off = []           # the same state a quarter, a half, three quarters of a breath off
            for quarter in (1, 2, 3):
                tw.reset(seed=ep.seed, options={**ep.reset_options, "motion_t0_s": t0 + quarter * breath_s / 4})
                off.append(np.linalg.norm(tw.set_state(st["state"][last - 1], step=last).tip_rest_m - rest[last]))
            assert max(off) > 2e-4, off        # elsewhere in the still lumen: the phase matters
