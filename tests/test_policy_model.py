"""The EndoLIFT model on the tiny `dummy` preset: the loss terms against hand-computed
values, Euler integration, the variants, the offline PaliGemma path, and inference."""

import numpy as np
import pytest
import torch

from endolift.policy import losses
from endolift.policy.config import PolicyConfig, preset
from endolift.errors import PolicyError
from endolift.policy.model import EndoLIFT, integrate


def _batch(b=4, instruction="normal navigation", size=32):
    g = torch.Generator().manual_seed(0)
    return {"image": torch.randint(0, 255, (b, 3, size, size), generator=g, dtype=torch.uint8),
            "instruction": [instruction] * b, "state": torch.zeros(b, 3),
            "actions": torch.rand((b, 32, 3), generator=g) * 2 - 1,
            "action_mask": torch.ones(b, 32, dtype=torch.bool)}


def test_free_bits_kl_and_beta_match_hand_computed_values():
    mu = torch.tensor([[0.0, 1.0], [2.0, 0.0]])
    logvar = torch.zeros(2, 2)
    # K = mu^2 / 2 -> [[0, .5], [2, 0]]; floored at .5 per dimension -> sums 1.0 and 2.5 -> mean 1.75
    assert torch.allclose(losses.kl_per_dim(mu, logvar), torch.tensor([[0.0, 0.5], [2.0, 0.0]]))
    assert losses.free_bits_kl(mu, logvar, 0.5).item() == pytest.approx(1.75)
    # sigma^2 = e: K = -(1 + 1 - 0 - e) / 2 = (e - 2) / 2 = 0.359 < .5 -> floored
    assert losses.free_bits_kl(torch.zeros(1, 1), torch.ones(1, 1), 0.5).item() == pytest.approx(0.5)
    assert losses.free_bits_kl(torch.zeros(1, 1), torch.ones(1, 1), 0.0).item() == pytest.approx((np.e - 2) / 2)
    assert [losses.beta(s, 1e-3, 500) for s in (0, 250, 500, 5000)] == [0.0, 5e-4, 1e-3, 1e-3]


def test_flow_path_and_euler_integration():
    a, eps = torch.full((1, 32, 3), 0.3), torch.full((1, 32, 3), -1.0)
    x, u = losses.flow_path(a, eps, torch.tensor([0.25]))
    assert torch.allclose(x, 0.75 * a + 0.25 * eps) and torch.allclose(u, eps - a)
    # the straight rectified-flow field v = eps - A takes x_1 = eps exactly to A in 20 steps
    out = integrate(lambda x_, tau: (eps - a).expand_as(x_), eps.clone(), 20)
    assert torch.allclose(out, a, atol=1e-6)
    # a linear field v = x: Euler gives x_1 (1 - 1/N)^N, near the exact x_1 / e
    x1 = torch.ones(2, 32, 3)
    out = integrate(lambda x_, tau: x_, x1, 20)
    assert torch.allclose(out, x1 * (1 - 1 / 20) ** 20, atol=1e-6)
    assert abs(out[0, 0, 0].item() - np.exp(-1)) < 0.01
    # the time passed to the field runs 1, 0.95, ..., 0.05
    seen = []
    integrate(lambda x_, tau: seen.append(float(tau[0])) or torch.zeros_like(x_), x1, 20)
    assert seen[0] == 1.0 and seen[-1] == pytest.approx(0.05)


def test_prior_fraction_one_conditions_the_flow_on_the_prior_not_the_posterior():
    torch.manual_seed(0)
    m = EndoLIFT(preset("dummy"))
    with torch.no_grad():
        for p in m.expert.parameters():
            p.add_(0.3 * torch.randn_like(p))        # zero-initialized modulation: let the latent matter
    other = EndoLIFT(preset("dummy"))
    other.load_state_dict(m.state_dict())
    with torch.no_grad():
        for p in other.posterior.parameters():
            p.add_(torch.randn_like(p))              # another posterior, the same everything else

    def flow(model, fraction):
        return model.compute_loss(_batch(), 10, torch.Generator().manual_seed(3), fraction)["flow"].item()

    assert flow(m, 1.0) == flow(other, 1.0)          # the latent came from the prior: the posterior is unread
    assert flow(m, 0.0) != flow(other, 0.0)
    assert flow(m, 0.5) != flow(other, 0.5)          # half the samples read it


def test_no_vtl_has_no_latent_parameters_and_is_otherwise_matched():
    torch.manual_seed(0)
    full, ablation = EndoLIFT(preset("dummy", "endolift")), EndoLIFT(preset("dummy", "no-vtl"))
    names = {n for n, _ in ablation.named_parameters()}
    assert ablation.posterior is None and ablation.expert.latent_in is None
    assert not any("posterior" in n or "latent" in n for n in names)
    extra = {n for n, _ in full.named_parameters()} - names
    assert extra and all(n.startswith("posterior.") or n.startswith("expert.latent_in.") for n in extra)
    out = ablation.compute_loss(_batch(), step=10)
    assert out["kl"].item() == 0.0 and torch.isfinite(out["loss"])


def test_modeflag_rejects_text_and_takes_a_bit():
    torch.manual_seed(0)
    m = EndoLIFT(preset("dummy", "modeflag"))
    with pytest.raises(PolicyError, match="takes no instruction text"):
        m.compute_loss({**_batch(), "mode_bit": torch.zeros(4, dtype=torch.long)}, 0)
    b = _batch(instruction="")
    with pytest.raises(PolicyError, match="needs mode_bits"):
        m.compute_loss(b, 0)
    assert torch.isfinite(m.compute_loss({**b, "mode_bit": torch.tensor([0, 1, 0, 1])}, 0)["loss"])
    text = EndoLIFT(preset("dummy", "endolift"))
    with pytest.raises(PolicyError, match="takes its mode from the instruction"):
        text.compute_loss({**_batch(), "mode_bit": torch.zeros(4, dtype=torch.long)}, 0)


def test_sample_actions_shape_and_seed_determinism():
    torch.manual_seed(0)
    m = EndoLIFT(preset("dummy")).eval()
    b = _batch(3)
    a = m.sample_actions(b["image"], b["instruction"], b["state"], generator=torch.Generator().manual_seed(4))
    again = m.sample_actions(b["image"], b["instruction"], b["state"], generator=torch.Generator().manual_seed(4))
    other = m.sample_actions(b["image"], b["instruction"], b["state"], generator=torch.Generator().manual_seed(5))
    assert a.shape == (3, 32, 3) and torch.equal(a, again) and not torch.equal(a, other)


def test_config_round_trips_and_locks_its_keys():
    cfg = preset("cpu", "no-vtl")
    assert PolicyConfig.from_dict(cfg.to_dict()) == cfg and cfg.expert.latent_dim == 0
    p = preset("paper")
    assert (p.expert.width, p.expert.depth, p.expert.heads, p.expert.latent_dim) == (1024, 8, 16, 32)
    assert p.backbone.weights == "google/paligemma2-3b-pt-224" and p.backbone.image_tokens == 256
    with pytest.raises(ValueError, match="unknown ActionExpertConfig keys"):
        PolicyConfig.from_dict({**cfg.to_dict(), "expert": {"widht": 3}})
    with pytest.raises(ValueError, match="unknown variant"):
        preset("cpu", "pi0")


def test_offline_tokenizer_covers_chinese_and_typos():
    torch.manual_seed(0)
    m = EndoLIFT(preset("dummy"))
    tok = m.backbone.tokenizer
    for text in ("urgent retraction", "紧急撤回", "forword navigaton", "请立即撤回 嗯"):
        ids = tok(text, add_special_tokens=False)["input_ids"]
        assert ids and tok.decode(ids) == text
    ids, mask = m.backbone.tokenize(["urgent retraction", "go"])
    n_img = preset("dummy").backbone.image_tokens
    assert (ids[:, :n_img] == m.backbone.image_token_id).all() and ids[0, n_img] == tok.bos_token_id
    assert mask[0].sum() > mask[1].sum()


def test_saved_paligemma_loads_back_offline_through_the_pretrained_path(tmp_path):
    """The code that loads google/paligemma2-3b-pt-224 loads a small PaliGemma saved with
    save_pretrained, offline, and gives the same prefix."""
    from dataclasses import replace

    from endolift.policy.prefix import Backbone

    from endolift.policy.paraphrases import tokenizer_corpus
    from endolift.policy.prefix import _small_paligemma
    from endolift.policy.tokenizer import build_tokenizer

    torch.manual_seed(0)
    cfg = preset("dummy").backbone
    tok = build_tokenizer(cfg.vocab_size, tokenizer_corpus())
    vlm = _small_paligemma(cfg, tok)
    vlm.save_pretrained(tmp_path / "pg")          # as the 3B model sits in its folder: no LoRA
    tok.save_pretrained(tmp_path / "pg")
    built = Backbone(cfg, vlm, tok).eval()        # fresh LoRA adapters start as the identity
    loaded = Backbone.build(replace(cfg, weights=str(tmp_path / "pg"))).eval()
    ids, mask = built.tokenize(["urgent retraction"])
    img = torch.randint(0, 255, (1, 3, cfg.image_size, cfg.image_size), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.allclose(built(img, ids, mask), loaded(img, *loaded.tokenize(["urgent retraction"])), atol=1e-5)
    with pytest.raises(PolicyError, match="nothing is downloaded at run time"):
        Backbone.build(replace(cfg, weights=str(tmp_path / "absent")))


def test_sampling_with_the_norms_modulation_batched_over_euler_steps_is_the_step_by_step_flow():
    """`sample_actions` computes every Euler step's norm scales and shifts in one batch;
    integrating the plain velocity(tau, z) step by step gives the same chunk."""
    import torch.nn.functional as F

    from endolift.policy.action_expert import tanh_gelu

    torch.manual_seed(0)
    m = EndoLIFT(preset("dummy")).eval()
    with torch.no_grad():
        for p in m.expert.parameters():
            p.add_(0.3 * torch.randn_like(p))      # zero-initialized modulation: make it matter
        batch = _batch(b=2)
        noise = (torch.randn(2, 32, 3, generator=torch.Generator().manual_seed(1)),
                 torch.randn(2, m.cfg.expert.latent_dim, generator=torch.Generator().manual_seed(2)))
        fast = m.sample_actions(batch["image"], batch["instruction"], batch["state"], noise=noise)
        encoded = m.embed_prefix(batch["image"], batch["instruction"])
        plain = integrate(lambda x_, tau: m.expert.velocity(encoded, batch["state"], x_, tau, noise[1]), noise[0],
                          m.cfg.flow.euler_steps)
    assert torch.allclose(fast, plain, atol=1e-6) and fast.abs().max() > 0.1
    x = torch.linspace(-8, 8, 4001)
    assert torch.allclose(tanh_gelu(x), F.gelu(x, approximate="tanh"), atol=1e-6)
