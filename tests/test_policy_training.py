"""Training on a small recorded dataset (dummy preset): the loss goes down, a resumed
run ends bit-identical to an uninterrupted one, the conditioning stage runs, the
offline evaluation reports the paper's metrics, and the shipped checkpoint behaves."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from endolift.policy.config import preset
from endolift.policy import SHIPPED, Policy
from endolift.policy.proprio import proprio_vector
from endolift.training.trainer import TrainConfig, train
from twin.route import route_cue


def _cfg(train_data, out, **kw):
    base = dict(data=str(train_data), out=str(out), steps=40, batch_size=8, lr=1e-3, warmup_steps=5, val_every=20,
                ckpt_every=20, loader_workers=0, val_batches=2)
    return TrainConfig(**{**base, **kw})


def _column(run, name):
    import csv

    return [float(r[name]) for r in csv.DictReader((run / "metrics.csv").open()) if r[name]]


def test_loss_decreases_and_resume_is_exact(train_data, tmp_path):
    a = tmp_path / "a"
    train(preset("dummy"), _cfg(train_data, a, steps=100, lr=2e-3, val_every=20, ckpt_every=50), progress=False)
    flow = _column(a, "flow")
    assert len(flow) == 100 and np.mean(flow[-20:]) < 0.8 * np.mean(flow[:20])
    assert len(_column(a, "val_flow")) == 5
    # interrupted after the checkpoint at step 50, then resumed: the same weights at 100
    b = tmp_path / "b"
    shutil.copytree(a, b)
    (b / "checkpoints" / "step_000100.pt").unlink()
    shutil.rmtree(b / "policy")
    train(preset("dummy"), _cfg(train_data, b, steps=100, lr=2e-3, val_every=20, ckpt_every=50), progress=False)
    wa = torch.load(a / "policy" / "model.pt", weights_only=True)
    wb = torch.load(b / "policy" / "model.pt", weights_only=True)
    assert wa.keys() == wb.keys() and all(torch.equal(wa[k], wb[k]) for k in wa)
    assert (a / "metrics.png").stat().st_size > 1000
    assert _column(b, "step") == list(range(1, 101))            # no step logged twice after the resume
    assert len(list((a / "checkpoints").glob("*.pt"))) == 2
    meta = json.loads((a / "policy" / "metadata.json").read_text())
    assert meta["steps"] == 100 and meta["stage"] == "base"


def test_resume_refuses_other_settings(train_data, tmp_path):
    from endolift.errors import PolicyError

    train(preset("dummy"), _cfg(train_data, tmp_path, steps=20), progress=False)
    with pytest.raises(PolicyError, match="other settings"):
        train(preset("dummy"), _cfg(train_data, tmp_path, steps=20, lr=5e-4), progress=False)
    with pytest.raises(PolicyError, match="other settings"):
        train(preset("dummy"), _cfg(train_data, tmp_path, steps=20, paraphrase_fraction=0.5), progress=False)
    # a run saved before a setting existed resumes while that setting keeps its default
    ckpt = sorted((tmp_path / "checkpoints").glob("step_*.pt"))[-1]
    state = torch.load(ckpt, weights_only=False)
    for key in ("paraphrase_fraction", "distractors"):
        del state["train_config"][key]
    torch.save(state, ckpt)
    assert (train(preset("dummy"), _cfg(train_data, tmp_path, steps=20), progress=False) / "model.pt").exists()


def test_train_language_lets_the_random_language_model_learn(train_data, tmp_path):
    from endolift.policy.checkpoint import load_policy_model
    from endolift.policy.model import EndoLIFT

    torch.manual_seed(0)
    init = EndoLIFT(preset("dummy"))
    embed = "backbone.vlm.base_model.model.model.language_model.embed_tokens.weight"
    before = init.state_dict()[embed].clone()
    frozen = load_policy_model(train(preset("dummy"), _cfg(train_data, tmp_path / "a", steps=5), progress=False))[0]
    free = load_policy_model(train(preset("dummy"), _cfg(train_data, tmp_path / "b", steps=5, train_language=True),
                                   progress=False))[0]
    assert torch.equal(frozen.state_dict()[embed], before)          # only LoRA on a frozen language model
    assert not torch.equal(free.state_dict()[embed], before)


def test_conditioning_stage_and_offline_evaluation(train_data, tmp_path):
    base = train(preset("dummy"), _cfg(train_data, tmp_path / "base", steps=20), progress=False)
    cond = train(preset("dummy"), _cfg(train_data, tmp_path / "cond", steps=10, stage="condition", condition_frames=40),
                 init=str(base), progress=False, command="endolift-twin train --stage condition")
    meta = json.loads((cond / "metadata.json").read_text())
    assert meta["stage"] == "condition" and meta["history"] == [""] and meta["init"] == str(base)
    # conditioning moves only the language adapters; vision and expert keep the base's control
    wb, wc = (torch.load(f / "model.pt", weights_only=True) for f in (base, cond))
    changed = {k for k in wb if not torch.equal(wb[k], wc[k])}
    assert changed and all("lora_" in k for k in changed)
    from endolift.evaluation.offline import EvalConfig, evaluate

    r = evaluate(Policy.load(cond), str(train_data), EvalConfig(bootstrap=50, swap_frames=16, pool_per_mode=4))
    for key in ("critical_advance_rate", "nav_direction_accuracy", "retraction_f1", "forward_mae", "bending_mae"):
        assert 0.0 <= r[key] <= 2.0 and r["ci95"][key][0] <= r[key] + 1e-9 <= r["ci95"][key][1] + 2e-9
    assert 0.0 <= r["canonical_ifa"] <= 1.0 and r["test_episodes"] == 1
    for key in ("heldout_ifa", "heldout_fresh_ifa", "heldout_dev_ifa"):
        assert set(r["pool"][key]) == {"english", "chinese", "oral", "noisy", "long", "all_unseen"}
    assert {"shift", "correct_sign_fraction", "flip_fraction"} <= set(r["instruction_swap"])
    swap = r["instruction_swap"]      # the raw-motor-unit shift is the normalized one times a_fwd's scale 60
    assert swap["shift_motor_units"] == pytest.approx(60 * swap["shift"])
    assert swap["shift_motor_units_ci95"][0] <= swap["shift_motor_units"] <= swap["shift_motor_units_ci95"][1]
    assert 0.0 <= r["pool"]["seen_canonical_ifa"] <= 1.0 and 0.0 <= r["pool"]["multi_instruction_flip"] <= 1.0
    assert 0.0 <= r["moving_only_accuracy"] <= 1.0 and 0.0 <= r["overall_direction_accuracy"] <= 1.0
    assert r["image_shuffle"]["bending_mae_forward"] >= 0.0 and r["method"] == "EndoLIFT"
    # a router in front of the same frozen policy: its own intent accuracy beside the policy's
    from endolift.baselines.routers import KeywordRouter

    routed = evaluate(KeywordRouter(Policy.load(cond)), str(train_data),
                      EvalConfig(bootstrap=5, swap_frames=8, pool_per_mode=4))
    assert routed["router_intent_accuracy"]["all_unseen"] == pytest.approx(24 / 44)
    assert routed["canonical_ifa"] == r["canonical_ifa"]       # canonical strings pass through unchanged
    from endolift.errors import PolicyError

    # --pools 2: the mean over pool 0 and pool 1, and pool 1 is the pool of the next seed
    small = dict(bootstrap=5, swap_frames=4, pool_per_mode=4)
    one, two = (evaluate(Policy.load(cond), str(train_data), EvalConfig(pools=k, **small))["pool"] for k in (1, 2))
    nxt = evaluate(Policy.load(cond), str(train_data), EvalConfig(seed=1, **small))["pool"]
    assert (one["pools"], two["pools"], two["frames"]) == (1, 2, 2 * one["frames"])
    for key in ("canonical_ifa", "separation"):
        assert two[key] == pytest.approx((one[key] + nxt[key]) / 2)
    assert two["heldout_dev_ifa"]["all_unseen"] == pytest.approx(
        (one["heldout_dev_ifa"]["all_unseen"] + nxt["heldout_dev_ifa"]["all_unseen"]) / 2)
    with pytest.raises(PolicyError, match="--pools must be at least 1"):
        EvalConfig(pools=0)
    # the modeflag variant: no text interface, IFA through the bit
    mf = train(preset("dummy", "modeflag"), _cfg(train_data, tmp_path / "mf", steps=10), progress=False)
    r = evaluate(Policy.load(mf), str(train_data), EvalConfig(bootstrap=20, swap_frames=8, pool_per_mode=4))
    assert r["pool"]["interface"] == "literal bit" and r["pool"]["heldout_ifa"].startswith("N/A")
    assert r["pool"]["multi_instruction_flip"].startswith("N/A") and r["method"] == "ModeFlag-LCRF"


def test_policy_predict_motor_units_batch_and_seed(train_data, tmp_path):
    folder = train(preset("dummy"), _cfg(train_data, tmp_path, steps=5), progress=False)
    policy = Policy.load(folder)
    rgb = np.full((480, 480, 3), 90, np.uint8)
    a = policy.predict(rgb, "urgent retraction", [10.0, 0.0, 0.0], seed=3)
    assert a.motor.shape == (32, 3) and np.allclose(a.motor, a.normalized * [60, 150, 150])
    assert np.array_equal(a.motor, policy.predict(rgb, "urgent retraction", [10.0, 0.0, 0.0], seed=3).motor)
    batch = policy.predict(np.stack([rgb, rgb]), ["urgent retraction", "forward navigation"], [0, 0, 0], seed=3)
    assert batch.motor.shape == (2, 32, 3)


@pytest.mark.skipif(not SHIPPED.is_dir(), reason="the shipped checkpoint is not in this checkout")
@pytest.mark.parametrize("realtime", [False, True], ids=["shipped", "distilled"])
def test_shipped_checkpoint_follows_the_instruction_in_a_straight_lumen(colon_twin, realtime):
    policy = Policy.shipped(realtime=realtime)
    assert policy.cfg.preset == "cpu"
    if realtime:        # the student of the shipped policy, with its backbone and a smaller expert
        assert policy.metadata["command"].startswith("endolift-twin distill")
        assert Path(policy.metadata["distilled_from"]).name == SHIPPED.name
        assert policy.cfg.expert.width < Policy.shipped().cfg.expert.width
    else:
        assert policy.metadata["command"].startswith(("endolift-twin train", "endolift-twin dagger"))
    obs = colon_twin.reset(seed=0, options={"bend_deg": (0.0, 0.0), "depth_mm": 0.0})   # the straight rectum
    proprio = proprio_vector(obs.depth_mm, obs.bend_deg, obs.motors) if policy.cfg.proprio else None
    route = route_cue(colon_twin.paths[obs.target], obs.tip_pos_m, obs.tip_quat_xyzw) if policy.cfg.route else None
    means = {}
    for text in ("urgent retraction", "forward navigation"):
        chunks = policy.predict(np.stack([obs.rgb] * 4), [text] * 4, [0.0, 0.0, 0.0], seed=0, proprio=proprio,
                                route=route).motor
        means[text] = chunks[..., 0].mean()
    assert means["urgent retraction"] > 0 > means["forward navigation"]


def test_cli_bench_policy_prints_latency_and_parameters():
    r = subprocess.run([sys.executable, "-m", "endolift.cli", "bench", "policy", "--runs", "5", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["chunk_ms_p50"] > 0 and d["chunk_ms_p95"] >= d["chunk_ms_p50"] and d["euler_steps"] == 20
    assert d["batch"] == 2 and d["threads"] == 1      # the runtime's plan: active + standby, one thread
    assert d["policy"].startswith("shipped, distilled") and d["expert"] == {"width": 64, "depth": 2}    # the loops' policy
    assert d["chunk_ms_p95_beside_twin"] >= d["chunk_ms_p50_beside_twin"] > 0
    assert d["parameters"]["paper"]["backbone"] > 2.9e9 and d["parameters"]["cpu"]["total"] < 2e7


def test_bench_policy_times_a_policy_with_proprioception(tmp_path):
    from dataclasses import replace

    from endolift.bench import bench_policy
    from endolift.policy.checkpoint import save_policy
    from endolift.policy.model import EndoLIFT

    folder = save_policy(EndoLIFT(replace(preset("dummy"), proprio=True)), tmp_path / "p", {"steps": 0})
    d = bench_policy(str(folder), runs=2, beside_twin=False)
    assert d["runs"] == 2 and d["chunk_ms_p50"] > 0 and "chunk_ms_p50_beside_twin" not in d


def test_bench_policy_times_beside_a_gl_twin(tmp_path):
    """The gl twin starts a render process of its own: the twin beside the policy must be
    able to (a daemonic process may not), or the chunks would be timed beside nothing."""
    from endolift.bench import bench_policy
    from endolift.policy.checkpoint import save_policy
    from endolift.policy.model import EndoLIFT
    from twin.config import RenderMode

    folder = save_policy(EndoLIFT(preset("dummy")), tmp_path / "p", {"steps": 0})
    d = bench_policy(str(folder), runs=3, render_mode=RenderMode(renderer="gl"))
    assert d["twin_beside"]["renderer"] == "gl" and d["chunk_ms_p95_beside_twin"] >= d["chunk_ms_p50_beside_twin"] > 0


def test_modeflag_refuses_either_way_of_training_the_language_interface(train_data, tmp_path):
    from endolift.errors import PolicyError

    with pytest.raises(PolicyError, match="^--paraphrase-fraction trains the language interface; modeflag has none$"):
        train(preset("dummy", "modeflag"), _cfg(train_data, tmp_path / "p", paraphrase_fraction=0.5), progress=False)
    with pytest.raises(PolicyError, match="^instruction conditioning trains the language interface; modeflag has none$"):
        train(preset("dummy", "modeflag"), _cfg(train_data, tmp_path / "c", stage="condition"), progress=False)


def test_modeflag_by_the_papers_protocol_learns_the_bit_from_the_frozen_endolift(train_data, tmp_path):
    """From the EndoLIFT checkpoint, on its own chunks: the backbone (LoRA included) stays
    the EndoLIFT's bit for bit, the expert and the new mode encoder learn."""
    from endolift.errors import PolicyError

    base = train(preset("dummy"), _cfg(train_data, tmp_path / "base", steps=6), progress=False)
    mf = train(preset("dummy", "modeflag"), _cfg(train_data, tmp_path / "mf", epochs=0.5, stage="modeflag"),
               init=str(base), progress=False)
    wb, wm = (torch.load(f / "model.pt", weights_only=True) for f in (base, mf))
    assert Policy.load(mf).cfg.variant == "modeflag"
    meta = json.loads((mf / "metadata.json").read_text())        # half a pass over the training samples
    assert meta["steps"] == meta["train_config"]["steps"] == -(-json.loads((tmp_path / "mf" / "run.json").read_text())[
        "train_samples"] // 16)
    assert all(torch.equal(wb[k], wm[k]) for k in wb if k.startswith("backbone."))
    assert any(not torch.equal(wb[k], wm[k]) for k in wb if k.startswith("expert."))
    assert any(k.startswith("expert.mode.") for k in wm) and not any(k.startswith("expert.mode.") for k in wb)
    with pytest.raises(PolicyError, match="--stage modeflag trains the modeflag variant"):
        train(preset("dummy"), _cfg(train_data, tmp_path / "bad", steps=2, stage="modeflag"), init=str(base),
              progress=False)
