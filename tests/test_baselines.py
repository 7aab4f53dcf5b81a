"""The paper's baselines: each trains on recorded sessions, saves a folder that
`--policy` loads, predicts H x 3 chunks from the paper's inputs, and is evaluated offline
with N/A where it has no language interface; DINOv2's real-weights path loads a model
saved locally."""

import json

import numpy as np
import pytest
import torch

from endolift.baselines.dino import DinoConfig, DinoEncoder
from endolift.baselines.heads import FlowHead, HeadConfig
from endolift.baselines.model import baseline_config
from endolift.errors import PolicyError
from endolift.evaluation.offline import NA, EvalConfig, evaluate
from endolift.policies import load_policy
from endolift.training.baseline import BaselineTrainConfig, train_baseline
from teleop.instructions import FORWARD_NAVIGATION, URGENT_RETRACTION

pytestmark = pytest.mark.training
SMALL_EVAL = EvalConfig(bootstrap=20, swap_frames=8, pool_per_mode=4)


def _train(method, data, out, steps=3):
    cfg = BaselineTrainConfig(data=(str(data),), out=str(out), steps=steps, batch_size=4, loader_workers=0,
                              val_every=2, warmup_steps=1, counterfactual=True, mirror=True)
    return train_baseline(baseline_config(method, image_size=32, patch_size=8), cfg, progress=False)


@pytest.mark.parametrize("method", ["dino-mlp", "qwen-mlp", "qwen-groot"])
def test_a_baseline_trains_saves_loads_and_predicts(method, train_data, tmp_path):
    folder = _train(method, train_data, tmp_path / "run")
    assert (folder / "baseline.json").is_file() and (folder / "model.pt").is_file()
    rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
    assert rows[0] == "step,loss,lr,samples_per_s,val_loss" and len(rows) == 4
    policy = load_policy(str(folder))
    assert policy.spec == str(folder) and policy.inputs.image_size == 32
    assert policy.inputs.instruction == ("none" if method == "dino-mlp" else "text")
    assert not policy.inputs.proprio and not policy.inputs.route          # the paper's inputs
    rgb = np.random.default_rng(0).integers(0, 255, (2, 480, 480, 3), dtype=np.uint8)
    texts = [FORWARD_NAVIGATION, URGENT_RETRACTION]
    a = policy.predict(rgb, texts, [0.0, 0.0, 0.0], seed=5)
    b = policy.predict(rgb, texts, [0.0, 0.0, 0.0], seed=5)
    assert a.motor.shape == (2, 32, 3) and np.array_equal(a.motor, b.motor)
    assert np.all(np.abs(a.normalized) <= 1.0)
    per_frame = policy.predict(rgb, texts, [0.0, 0.0, 0.0], seed=[5, 6])
    assert per_frame.motor.shape == (2, 32, 3)
    if method == "qwen-groot":      # a generative head: another noise draw, another chunk
        assert not np.array_equal(policy.predict(rgb, texts, [0, 0, 0], seed=6).motor, a.motor)
    r = evaluate(policy, str(train_data), SMALL_EVAL)
    assert r["method"] == {"dino-mlp": "DINOv2 + MLP", "qwen-mlp": "Qwen3-VL + MLP",
                           "qwen-groot": "Qwen3-VL + GR00T"}[method]
    assert 0.0 <= r["nav_direction_accuracy"] <= 1.0 and 0.0 <= r["moving_only_accuracy"] <= 1.0
    if method == "dino-mlp":
        assert r["instruction_swap"] == NA and r["pool"]["heldout_ifa"] == NA and r["canonical_ifa"] == NA
    else:
        assert isinstance(r["pool"]["multi_instruction_flip"], float)
        assert set(r["pool"]["heldout_ifa"]) == {"english", "chinese", "oral", "noisy", "long", "all_unseen"}
    json.dumps(r)


def test_the_same_seed_trains_the_same_weights(train_data, tmp_path):
    a, b = (_train("dino-mlp", train_data, tmp_path / k, steps=2) for k in "ab")
    wa, wb = (torch.load(f / "model.pt", weights_only=True) for f in (a, b))
    assert all(torch.equal(wa[k], wb[k]) for k in wa)


def test_dinov2_loads_real_weights_from_a_local_folder(tmp_path):
    from transformers import Dinov2Config, Dinov2Model

    torch.manual_seed(0)
    saved = Dinov2Model(Dinov2Config(image_size=32, patch_size=8, hidden_size=32, num_hidden_layers=1,
                                     num_attention_heads=2)).eval()
    saved.save_pretrained(tmp_path / "dinov2")
    enc = DinoEncoder.build(DinoConfig(weights=str(tmp_path / "dinov2"), image_size=32)).eval()
    images = torch.randint(0, 255, (2, 3, 32, 32), dtype=torch.uint8)
    tokens, mask = enc(images, ["", ""])
    x = (images.float() / 255 - enc.mean) / enc.std
    assert torch.allclose(tokens, saved(pixel_values=x).last_hidden_state) and mask.all()
    with pytest.raises(PolicyError, match="weights folder .*missing does not exist"):
        DinoEncoder.build(DinoConfig(weights=str(tmp_path / "missing")))


def test_the_flow_head_starts_as_the_identity_flow_and_integrates_from_the_noise():
    """adaLN-zero: an untrained head's blocks pass the tokens through, so its 4 Euler
    steps move the noise by the output layer's velocity only."""
    torch.manual_seed(0)
    head = FlowHead(HeadConfig(kind="flow", width=16, depth=2, heads=2), context_dim=8)
    ctx, state = torch.randn(2, 5, 8), torch.zeros(2, 3)
    x1 = torch.randn(2, 32, 3)
    v = head.velocity(x1, torch.ones(2), state, ctx, None)
    out = head.sample(ctx, state, x1)
    assert out.shape == (2, 32, 3) and not torch.equal(out, x1)
    ctx2 = torch.randn(2, 5, 8)      # the blocks start as the identity: the context does not matter yet
    assert torch.allclose(head.velocity(x1, torch.ones(2), state, ctx2, None), v)
    target, mask = torch.zeros(2, 32, 3), torch.ones(2, 32, dtype=torch.bool)
    assert float(head.loss(ctx, state, target, mask, torch.Generator().manual_seed(0)).detach()) > 0
