"""The Qwen3-VL baselines' image-language prefix: shapes, image tokens, instruction
sensitivity, determinism, gradients into the vision tower, Qwen's own patch layout, and
the local-folder weights path (offline)."""

import json

import pytest
import torch

from endolift.baselines.qwen_vl import QwenVLConfig, QwenVLPrefix, offline_qwen_tokenizer
from endolift.errors import PolicyError

IMAGE_TOKENS = (64 // 8) ** 2 // 2 ** 2           # 16 per image


@pytest.fixture(scope="module")
def tokenizer():
    return offline_qwen_tokenizer()


@pytest.fixture(scope="module")
def prefix(tokenizer):
    torch.manual_seed(0)
    return QwenVLPrefix.build(QwenVLConfig(), tokenizer).eval()


def _images(n=2, seed=1):
    return torch.randint(0, 256, (n, 3, 64, 64), dtype=torch.uint8, generator=torch.Generator().manual_seed(seed))


def test_forward_shapes_image_tokens_and_instruction_sensitivity(prefix):
    images = _images()
    with torch.no_grad():
        tokens, mask = prefix(images, ["advance the scope", "urgent retraction"])
        again, mask2 = prefix(images, ["advance the scope", "urgent retraction"])
        swapped, _ = prefix(images, ["urgent retraction", "advance the scope"])
    assert tokens.dtype == torch.float32 and tokens.shape[0] == 2 and tokens.shape[2] == 128 == prefix.width
    assert mask.dtype == torch.bool and mask.shape == tokens.shape[:2] and torch.isfinite(tokens).all()
    ids, _, types = prefix.tokenize(["advance the scope", "urgent retraction"])
    assert (ids == prefix.model.config.image_token_id).sum(1).tolist() == [IMAGE_TOKENS] * 2
    assert types.sum(1).tolist() == [IMAGE_TOKENS] * 2 and mask[:, : 1 + IMAGE_TOKENS].all()
    assert torch.equal(tokens, again) and torch.equal(mask, mask2)                     # same inputs, same output
    pooled, pooled_swapped = prefix.pooled(tokens, mask), prefix.pooled(swapped, mask)
    assert pooled.shape == (2, 128)
    assert not torch.allclose(pooled[0], pooled_swapped[0], atol=1e-5)                 # the instruction matters


def test_same_seed_same_model(tokenizer, prefix):
    torch.manual_seed(0)
    other = QwenVLPrefix.build(QwenVLConfig(), tokenizer).eval()
    with torch.no_grad():
        a, _ = prefix(_images(), ["go forward", "pull back"])
        b, _ = other(_images(), ["go forward", "pull back"])
    assert torch.equal(a, b)


def test_gradient_reaches_the_vision_tower(tokenizer):
    torch.manual_seed(0)
    model = QwenVLPrefix.build(QwenVLConfig(), tokenizer)
    tokens, mask = model(_images(), ["advance the scope", "pull back"])
    model.pooled(tokens, mask).sum().backward()
    grad = model.model.visual.patch_embed.proj.weight.grad
    assert grad is not None and grad.abs().sum() > 0


def test_patches_are_laid_out_as_qwens_image_processor_lays_them_out(prefix):
    from transformers.models.qwen2_vl.image_processing_pil_qwen2_vl import Qwen2VLImageProcessorPil

    images = _images()
    processor = Qwen2VLImageProcessorPil(patch_size=8, merge_size=2, temporal_patch_size=2, do_resize=False,
                                         image_mean=[0.5] * 3, image_std=[0.5] * 3)
    ref = processor(images=[im.permute(1, 2, 0).numpy() for im in images], return_tensors="pt")
    pixels, grid = prefix.patchify(images)
    assert torch.equal(grid, ref["image_grid_thw"])
    torch.testing.assert_close(pixels, ref["pixel_values"], rtol=0, atol=1e-6)


@pytest.mark.parametrize("head", [False, True], ids=["Qwen3VLModel", "Qwen3VLForConditionalGeneration"])
def test_weights_load_from_a_local_folder(tmp_path, tokenizer, prefix, head):
    folder = tmp_path / "qwen"
    if head:        # a full checkpoint, as Qwen publishes them: the prefix takes its .model
        from transformers import Qwen3VLForConditionalGeneration

        full = Qwen3VLForConditionalGeneration(prefix.model.config)
        full.model.load_state_dict(prefix.model.state_dict())
        full.save_pretrained(folder)
    else:
        prefix.model.save_pretrained(folder)
    tokenizer.save_pretrained(folder)
    (folder / "preprocessor_config.json").write_text(json.dumps({"image_mean": [0.5] * 3, "image_std": [0.5] * 3}))
    loaded = QwenVLPrefix.build(QwenVLConfig(weights=str(folder))).eval()
    texts = ["advance the scope", "紧急撤回"]
    with torch.no_grad():
        want, want_mask = prefix(_images(), texts)
        got, got_mask = loaded(_images(), texts)
    assert torch.equal(got_mask, want_mask)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-6)


def test_a_missing_weights_folder_is_one_line_naming_it(tmp_path):
    missing = tmp_path / "no-such-qwen"
    with pytest.raises(PolicyError) as e:
        QwenVLPrefix.build(QwenVLConfig(weights=str(missing)))
    assert str(missing) in str(e.value) and "\n" not in str(e.value)
