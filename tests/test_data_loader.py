"""The training loader: samples of (frame, instruction, previous action, next 32
actions, horizon mask), normalized by [60, 150, 150], on an episode-level 90/5/5 split
with seed 42 that never shares an episode."""

import numpy as np
import pytest
import torch

from endolift.training.data import LoaderConfig, SessionDataset, chunk_targets, index_episodes, split_episodes
from sessions import TRIGGERED, plan, record_short
from teleop.errors import SessionError
from teleop.sessions.splits import split_names, split_sizes


@pytest.fixture(scope="module")
def folder(colon_twin, tmp_path_factory):
    d = tmp_path_factory.mktemp("data")
    record_short(colon_twin, d / "a.h5", [plan(0, 1), plan(1, 2, TRIGGERED, trigger_fraction=0.03,
                                                                    instruction="failed recovery navigation")],
                 max_steps=40)
    record_short(colon_twin, d / "b.h5", [plan(0, 3), plan(1, 4)], max_steps=12)
    return d


def test_split_is_the_papers_and_never_shares_an_episode(folder):
    assert split_sizes(185) == (166, 9, 10)
    names = [f"f{k // 10}/episode_{k % 10:06d}" for k in range(185)]
    parts = split_names(names)
    assert [len(parts[s]) for s in ("train", "valid", "test")] == [166, 9, 10]
    assert set(parts["train"]).isdisjoint(parts["valid"]) and set(parts["train"]).isdisjoint(parts["test"])
    assert set(parts["valid"]).isdisjoint(parts["test"]) and sorted(sum(parts.values(), [])) == sorted(names)
    assert split_names(list(reversed(names))) == parts            # order-free: a function of the set
    assert split_names(names, seed=7) != parts
    refs = index_episodes(sorted(folder.glob("*.h5")))
    by = split_episodes(refs)
    assert sorted(r.key for s in by.values() for r in s) == sorted(r.key for r in refs)
    assert [len(by[s]) for s in ("train", "valid", "test")] == [2, 1, 1]
    sizes = {s: len(SessionDataset(folder, s)) for s in ("train", "valid", "test")}
    assert sum(sizes.values()) == sum(r.length for r in refs)


def test_sample_shapes_normalization_and_previous_action(folder):
    ds = SessionDataset(folder, "train")
    from teleop.sessions.reader import SessionReader

    for i in (0, 5, len(ds) - 1):
        s = ds[i]
        assert s["image"].shape == (3, 224, 224) and s["image"].dtype == torch.uint8
        assert s["actions"].shape == (32, 3) and s["action_mask"].shape == (32,) and s["state"].shape == (3,)
        e, t = ds.locate(i)
        ref = ds.episodes[e]
        with SessionReader(ref.file) as r:
            st = r.episode(ref.episode).steps
        scale = np.array([60.0, 150.0, 150.0])
        assert np.allclose(s["state"].numpy(), st["prev_action"][t] / scale, atol=1e-6)
        n_valid = int(s["action_mask"].sum())
        assert np.allclose(s["actions"][:n_valid].numpy(), st["action"][t:t + n_valid] / scale, atol=1e-6)
        assert torch.all(s["actions"][~s["action_mask"]] == 0)
        assert s["instruction"] == st["instruction"][t]
    full = SessionDataset(folder, "train", LoaderConfig(image_size=None))
    assert full[0]["image"].shape == (3, 480, 480)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=4, shuffle=True,
                                                  generator=torch.Generator().manual_seed(0))))
    assert batch["image"].shape == (4, 3, 224, 224) and batch["actions"].shape == (4, 32, 3)
    assert len(batch["instruction"]) == 4


def test_horizon_mask_stops_at_the_episode_end_and_at_an_instruction_switch():
    a = np.arange(10, dtype=np.float32)[:, None].repeat(3, 1)
    ins = np.array(["normal navigation"] * 6 + ["urgent retraction"] * 4)
    target, mask = chunk_targets(a, ins, 2, 32)
    assert mask.tolist() == [True] * 4 + [False] * 28              # steps 2..5, then the switch at 6
    assert np.allclose(target[:4, 0], [2, 3, 4, 5]) and np.all(target[4:] == 0)
    target, mask = chunk_targets(a, ins, 7, 32)
    assert mask.sum() == 3 and np.allclose(target[:3, 0], [7, 8, 9])    # the episode ends at 10
    assert chunk_targets(a, ins, 9, 4)[1].tolist() == [True, False, False, False]


def test_recorded_trigger_masks_the_retraction_out_of_forward_chunks(folder):
    for split in ("train", "valid", "test"):
        ds = SessionDataset(folder, split)
        for e, ref in enumerate(ds.episodes):
            if ref.key != "a/episode_000001":
                continue
            start = sum(r.length for r in ds.episodes[:e])
            instr = [ds[start + t]["instruction"] for t in range(ref.length)]
            k = instr.index("urgent retraction")
            before = ds[start + k - 1]
            assert before["action_mask"].tolist() == [True] + [False] * 31
            after = ds[start + k]
            assert after["actions"][0, 0] > 0 and after["instruction"] == "urgent retraction"
            return
    raise AssertionError("triggered episode not found")


def test_loader_errors_are_one_line(tmp_path):
    with pytest.raises(SessionError, match="does not exist"):
        SessionDataset(tmp_path / "nowhere")
    with pytest.raises(SessionError, match="no session files"):
        SessionDataset(tmp_path)
    with pytest.raises(SessionError, match="split must be one of"):
        SessionDataset(tmp_path, "training")


def test_frames_come_from_a_cache_equal_to_resizing_the_stored_frame(folder, tmp_path, monkeypatch):
    import os

    from endolift.training.frame_cache import cache_dir, cached_frames
    from twin.policy_frame import policy_frame
    from teleop.sessions.reader import SessionReader

    monkeypatch.setenv("ENDOLIFT_TWIN_CACHE", str(tmp_path))
    path = folder / "b.h5"
    frames = cached_frames(path, 64, progress=False)
    with SessionReader(path) as r:
        assert frames.shape == (r.num_steps, 64, 64, 3)
        assert all(np.array_equal(frames[i], policy_frame(r.frame(i), 64)) for i in (0, r.num_steps - 1))
    assert len(list(cache_dir().glob("b-*.npy"))) == 1
    cached = SessionDataset(folder, "train", LoaderConfig(image_size=64))
    direct = SessionDataset(folder, "train", LoaderConfig(image_size=64, frame_cache=False))
    assert all(torch.equal(cached[i]["image"], direct[i]["image"]) for i in (0, len(cached) - 1))
    os.utime(path, ns=(0, 0))                   # a replaced file is decoded again, under a new key
    cached_frames(path, 64, progress=False)
    assert len(list(cache_dir().glob("b-*.npy"))) == 2


def test_proprioception_is_the_state_at_each_frame(folder):
    from endolift.policy.proprio import proprio_vector
    from teleop.sessions.reader import SessionReader

    ds = SessionDataset(folder, "train", LoaderConfig(image_size=64, proprio=True))
    s0, s5 = ds[0], ds[5]
    assert s0["state"].shape == (9,)
    e, _ = ds.locate(5)
    ref = ds.episodes[e]
    with SessionReader(ref.file) as r:
        ep = r.episode(ref.episode)
        want = proprio_vector(ep.steps["depth"][4], ep.steps["bend"][4], ep.steps["motors"][4])   # after step 4
        m0 = ep.initial_state[-4:]
    assert np.allclose(s5["state"][3:].numpy(), want)
    # the first frame: the scope at rest where the episode starts, achieved = commanded
    first = s0["state"][3:].numpy()
    assert np.isclose(first[0], first[1], atol=1e-6) and np.isclose(first[1], -m0[0] / 6000.0, atol=1e-6)


def test_mirror_negates_exactly_the_left_right_and_up_down_quantities(folder):
    from endolift.policy.proprio import LR_INDICES, UD_INDICES, proprio_vector
    from endolift.training.mirror import MirrorView, mirror_sample

    # the indices the mirror negates are those of the proprioception's bends and motors
    depth, bend, motors = 80.0, np.array([12.0, -30.0]), np.array([-1600.0, 0.0, -1500.0, 600.0])
    p = proprio_vector(depth, bend, motors)
    lr = proprio_vector(depth, bend * [1, -1], motors * [1, 1, -1, 1])
    ud = proprio_vector(depth, bend * [-1, 1], motors * [1, 1, 1, -1])
    assert np.allclose(lr[list(LR_INDICES)], -p[list(LR_INDICES)]) and np.delete(lr, LR_INDICES).tolist() == \
        np.delete(p, LR_INDICES).tolist()
    assert np.allclose(ud[list(UD_INDICES)], -p[list(UD_INDICES)]) and np.delete(ud, UD_INDICES).tolist() == \
        np.delete(p, UD_INDICES).tolist()

    ds = SessionDataset(folder, "train", LoaderConfig(image_size=64, proprio=True))
    s = ds[7]
    m = mirror_sample(s, left_right=True, up_down=False)
    assert torch.equal(m["image"], s["image"].flip(-1)) and not torch.equal(m["image"], s["image"])
    assert torch.equal(m["actions"][:, 2], -s["actions"][:, 2]) and torch.equal(m["actions"][:, :2], s["actions"][:, :2])
    assert torch.equal(m["state"][[2, 6, 8]], -s["state"][[2, 6, 8]])          # previous a_lr, bend lr, M3
    assert torch.equal(m["state"][[0, 1, 3, 4, 5, 7]], s["state"][[0, 1, 3, 4, 5, 7]])
    both = mirror_sample(s, left_right=True, up_down=True)
    assert torch.equal(both["image"], s["image"].flip(-1).flip(-2))
    assert torch.equal(both["state"][[1, 5, 7]], -s["state"][[1, 5, 7]])       # previous a_ud, bend ud, M4
    back = mirror_sample(both, left_right=True, up_down=True)
    assert all(torch.equal(back[k], s[k]) for k in ("image", "state", "actions", "action_mask"))
    assert mirror_sample(s, False, False) is s

    # the draw: a function of (seed, sample, step), about half of each axis mirrored
    view = MirrorView(ds, seed=0)
    assert torch.equal(view.sample(7, 3)["image"], view.sample(7, 3)["image"])
    flips = np.array([[not torch.equal(view.sample(i % len(ds), step)["actions"][:, k], ds[i % len(ds)]["actions"][:, k])
                       for k in (1, 2)] for step, i in enumerate(range(200))])
    moving = np.array([[bool(ds[i % len(ds)]["actions"][:, k].abs().sum() > 0) for k in (1, 2)] for i in range(200)])
    rate = flips.sum(0) / moving.sum(0)
    assert np.all((rate > 0.35) & (rate < 0.65)), rate


def test_color_jitter_changes_only_the_frame_and_keeps_where_it_is_darkest(folder):
    from endolift.training.color_jitter import ColorJitterConfig, ColorJitterView, jitter_image

    ds = SessionDataset(folder, "train", LoaderConfig(image_size=64, proprio=True))
    view = ColorJitterView(ds, seed=0)
    s, j = ds[7], view.sample(7, 3)
    assert torch.equal(j["image"], view.sample(7, 3)["image"])                 # resume stays exact
    assert not torch.equal(j["image"], view.sample(7, 4)["image"])             # a new draw each step
    assert j["image"].dtype == torch.uint8 and j["image"].shape == s["image"].shape
    assert all(torch.equal(j[k], s[k]) for k in ("state", "actions", "action_mask")) and j["instruction"] == s["instruction"]

    # each factor is monotone, so a lumen stays the darkest place in the frame
    ramp = torch.linspace(20, 235, 64).repeat(3, 64, 1).round().to(torch.uint8)       # dark left, bright right
    means = []
    for k in range(50):
        out = jitter_image(ramp, np.random.default_rng([0, k]), ColorJitterConfig()).float()
        assert torch.all(out[:, :, 1:] >= out[:, :, :-1])
        means.append(out.mean().item())
    assert np.std(means) > 10.0                                                 # exposures really vary
    assert torch.equal(jitter_image(ramp, np.random.default_rng(0), ColorJitterConfig(0, 0, 0, 0)), ramp)


def test_paraphrase_cotraining_changes_only_the_instruction_and_keeps_its_mode(folder):
    from endolift.training.trainer import ParaphraseView
    from teleop.instructions import mode_of

    ds = SessionDataset(folder, "all", LoaderConfig(image_size=64))
    view = ParaphraseView(ds, fraction=0.5, seed=0, distractors=True)
    assert view.sample(5, 9)["instruction"] == view.sample(5, 9)["instruction"]      # resume stays exact
    changed, kinds = 0, set()
    for step in range(200):
        i = (step * 7) % len(ds)
        s, v = ds[i], view.sample(i, step)
        assert all(torch.equal(v[k], s[k]) for k in ("image", "state", "actions", "action_mask"))
        if v["instruction"] != s["instruction"]:
            changed += 1
            kinds.add(mode_of(s["instruction"]))
    assert 70 <= changed <= 130 and len(kinds) == 2          # about half, of both modes
    assert all(ParaphraseView(ds, 0.0, 0, True).sample(i, 3)["instruction"] == ds[i]["instruction"]
               for i in range(len(ds)))


def test_training_paraphrases_never_produce_a_held_out_command():
    from endolift.policy.paraphrases import (FORWARD, HELD_OUT, HELD_OUT_DEV, HELD_OUT_FRESH, NEVER_TRAINED, RETRACT,
                                             instruction_variant)

    held = [{t for v in d.values() for t, _ in v} for d in (HELD_OUT, HELD_OUT_FRESH, HELD_OUT_DEV)]
    assert len(set().union(*held)) == 132 and not set().union(*held) & set(FORWARD + RETRACT)
    rng = np.random.default_rng(0)
    drawn = {instruction_variant(bool(k % 2), rng, distractors=k % 3 == 0) for k in range(30000)}
    assert not drawn & (held[1] | held[2])
    # the first release's ASR confusions (advance -> advanse, pull -> pul) reach two of the project's noisy commands
    assert drawn & held[0] == {"advanse the scope", "pul back"}
    # word dropout reaches seven of them ("withdraw quickly" -> "withdraw" + filler "now"); those draws are drawn again
    rng = np.random.default_rng(0)
    dropped = {instruction_variant(bool(k % 2), rng, distractors=k % 3 == 0, word_dropout=0.25) for k in range(30000)}
    assert not dropped & NEVER_TRAINED and len(dropped) > 1.5 * len(drawn)
    # distractors keep the command: every retraction draw without perturbation still holds a retraction phrase
    rng = np.random.default_rng(1)
    from endolift.policy.paraphrases import with_distractor
    for k in range(200):
        text = str(rng.choice(RETRACT))
        out = with_distractor(text, True, rng)
        assert text in out and not any(f in out for f in FORWARD if len(f) > 8)


def test_word_dropout_keeps_at_least_one_word_in_order_and_drops_about_its_share():
    from endolift.policy.paraphrases import drop_words

    rng = np.random.default_rng(0)
    text = "pull the scope out right away"
    words = text.split()
    outs = [drop_words(text, 0.3, rng) for _ in range(2000)]
    for out in outs:
        kept = out.split()
        assert kept and kept == [w for w in words if w in kept]          # a subsequence: order kept
    assert 0.25 < 1 - np.mean([len(o.split()) for o in outs]) / len(words) < 0.35
    zh = [drop_words("紧急撤回", 0.5, rng) for _ in range(200)]             # Chinese: by character
    assert all(z and set(z) <= set("紧急撤回") for z in zh) and len(set(zh)) > 5
    assert {drop_words("go", 0.9, rng) for _ in range(50)} == {"go"}
    assert drop_words(text, 0.0, rng) == text
