"""Training: base imitation on recorded sessions, then the paper's
instruction-conditioning stage. Fixed seed; checkpoints resume exactly (the data
order and every noise draw are functions of the seed and the step); a metrics CSV and
plot; periodic validation loss on fixed validation batches. On a GPU where torch sees
one, else the CPU (every noise draw is made on the CPU, so the draws do not depend on
the device). Under torchrun each process trains on its part of every batch
(`endolift.training.distributed`) and the result is the one process's, to
floating-point rounding."""

from __future__ import annotations

import copy
import csv
import json
import math
import time
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from endolift.policy.checkpoint import save_policy
from endolift.policy.config import PolicyConfig
from endolift.policy.paraphrases import instruction_variant
from endolift.training import distributed
from endolift.training.color_jitter import ColorJitterView
from endolift.training.lerobot_data import LeRobotFolderDataset, LeRobotKeys, is_lerobot_folder
from endolift.training.data import LoaderConfig, SessionDataset, StepView, find_sessions, sample_at
from endolift.training.mirror import MirrorView
from endolift.errors import PolicyError
from twin.flags import option
from teleop.instructions import CANONICAL, mode_of
from twin.mode import Mode


@dataclass(frozen=True, kw_only=True)
class SampleOptions:
    """What the training samples are: which demonstrations, which labels, which views.
    Shared by `train` and DAgger's fine-tuning (`DaggerConfig`), flags of both commands."""

    skip_failed: bool = option(False, "leave out demonstrations whose episode failed (DAgger rounds stay)")
    counterfactual: bool = option(False, "also train every frame that has steps/label_other (see relabel) under "
                                         "the other instruction")
    prior_fraction: float = option(0.0, "share of training samples whose latent is drawn from the prior, as at "
                                        "inference (EndoLIFT.compute_loss)")
    train_language: bool = option(False, "the random-init language model learns in full, not only its LoRA "
                                          "adapters (cpu preset; not in conditioning)")
    mirror: bool = option(False, "mirror training samples at random, left/right and up/down (frame, bends and "
                                 "actions; training.mirror)")
    color_jitter: bool = option(False, "training frames under random gamma, white balance, contrast and "
                                       "brightness (training.color_jitter)")
    paraphrase_fraction: float = option(0.0, "base stage: share of samples shown with a paraphrase of their mode "
                                             "(co-training)")
    distractors: bool = option(False, "paraphrases also joined with a distractor: a scene clause, a reason or the "
                                      "other mode negated (paraphrases.with_distractor)")
    word_dropout: float = option(0.0, "paraphrases: each word (Chinese: character) left out with this probability, "
                                      "at least one kept")

    def __post_init__(self):
        for flag, value in (("--prior-fraction", self.prior_fraction),
                            ("--paraphrase-fraction", self.paraphrase_fraction), ("--word-dropout", self.word_dropout)):
            if not 0.0 <= value <= 1.0:
                raise PolicyError(f"{flag} must be between 0 and 1, got {value}")

    def sample_options(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(SampleOptions)}


@dataclass(frozen=True, kw_only=True)
class RunOptions(SampleOptions):
    """How a training run goes: its data, budget, schedule, seed, validation and checkpoints.
    Shared by `train` and `baseline train` (`endolift.training.baseline`), so a baseline gets
    EndoLIFT's budget by the same flags."""

    data: str | tuple[str, ...]       # folder(s) of session files (DAgger: the demonstrations and its rounds)
    out: str
    steps: int = option(3000, "optimizer steps (updates)")
    batch_size: int = option(32, "the global batch (split evenly across torchrun processes)")
    lr: float = option(3e-4, "peak learning rate (AdamW, warm-up then cosine)")
    weight_decay: float = 0.01
    warmup_steps: int = 100
    seed: int = option(0, "data order and every noise draw")
    val_every: int = option(250, "steps between validation losses")
    val_batches: int = 4
    ckpt_every: int = option(250, "steps between checkpoints (a killed run resumes from the last)")
    loader_workers: int = option(1, "data loader processes")


@dataclass(frozen=True, kw_only=True)
class TrainConfig(RunOptions):
    # a LeRobotDataset folder as --data: which of its features are the policy's inputs (LeRobotKeys)
    lerobot_camera: str = option("observation.images.tip", "with a LeRobotDataset folder: its camera (video) key")
    lerobot_action: str = option("action", "... its action key ([3] motor units)")
    lerobot_prev_action: str = option("observation.prev_action", "... its previous-action key ('': the row before)")
    epochs: float = option(0.0, "if above 0: this many passes over the training samples, instead of --steps "
                                "(the paper's ModeFlag: 2)")
    stage: str = option("base", "base imitation; the instruction-conditioning stage (needs --init); or ModeFlag by "
                                "the paper's protocol (--init an EndoLIFT: its frozen chunks as targets, only the mode "
                                "encoder and the action expert learn)", choices=["base", "condition", "modeflag"])
    # instruction-conditioning stage (stage = "condition")
    condition_frames: int = option(1200, "frames sampled for the conditioning stage")
    anchor_fraction: float = option(0.2, "canonical-anchor mixture of conditioning")
    device: str = option("auto", "auto: this process's GPU where torch sees CUDA (one per torchrun process, over "
                                 "NCCL), else the CPU (gloo)", choices=["auto", "cpu", "cuda"])

    def __post_init__(self):
        super().__post_init__()
        if self.paraphrase_fraction and self.stage == "condition":
            raise PolicyError("--paraphrase-fraction is for the base stage; conditioning shows paraphrases "
                              "with --anchor-fraction")


class TeacherChunks(Dataset):
    """The paper's ModeFlag targets: each sample's chunk replaced by the frozen teacher's
    (the EndoLIFT it starts from) under the sample's canonical instruction, every step
    valid. Labelled once, in batches, one fixed noise draw per sample."""

    def __init__(self, base: Dataset, teacher, batch: int = 64, progress: bool = True):
        self.base = base
        chunks = []
        with torch.no_grad():
            for k in tqdm(range(0, len(base), batch), desc="teacher chunks", unit="batch", disable=not progress):
                rows = [base[i] for i in range(k, min(k + batch, len(base)))]
                chunks.append(teacher.sample_actions(torch.stack([r["image"] for r in rows]),
                                                     [r["instruction"] for r in rows],
                                                     torch.stack([r["state"] for r in rows]),
                                                     noise=teacher.frames_noise(range(k, k + len(rows)))).clamp(-1, 1))
        self.chunks = torch.cat(chunks)

    def __len__(self):
        return len(self.base)

    def __getitem__(self, i):
        s = dict(self.base[i])
        s["actions"] = self.chunks[i]
        s["action_mask"] = torch.ones_like(s["action_mask"])
        return s


class ModeFlagView(Dataset):
    """ModeFlag samples: the instruction becomes a bit, the text the neutral prompt."""

    def __init__(self, base: Dataset):
        self.base = base

    def __len__(self):
        return len(self.base)

    def __getitem__(self, i):
        s = dict(self.base[i])
        s["mode_bit"] = int(mode_of(s["instruction"]) == Mode.RETRACT)
        s["instruction"] = ""
        return s


class ConditioningView(StepView):
    """The conditioning stage's samples: a fixed set of frames, each shown with a
    paraphrase of its mode (perturbed on the fly) or, 20 % of the time, the canonical
    anchor. The draw is a function of (seed, sample, step), so resume stays exact."""

    def __init__(self, base: Dataset, frames: int, anchor_fraction: float, seed: int, distractors: bool = False,
                 word_dropout: float = 0.0):
        rng = np.random.default_rng(seed)
        super().__init__(base)
        self.index = rng.choice(len(base), size=min(frames, len(base)), replace=False)
        self.anchor_fraction, self.seed, self.distractors = anchor_fraction, seed, distractors
        self.word_dropout = word_dropout

    def __len__(self):
        return len(self.index)

    def sample(self, i: int, step: int) -> dict:
        s = dict(self.base[int(self.index[i])])
        retract = mode_of(s["instruction"]) == Mode.RETRACT
        rng = np.random.default_rng([self.seed, i, step])
        if rng.random() < self.anchor_fraction:
            s["instruction"] = CANONICAL[int(retract)]
        else:
            s["instruction"] = instruction_variant(retract, rng, self.distractors, self.word_dropout)
        return s


class ParaphraseView(StepView):
    """Co-training on paraphrases in the base stage: each sample, with probability
    `fraction`, shown with a paraphrase of its mode instead of its canonical instruction,
    meant to keep what conditioning taught the language path through a fine-tune of the
    whole network (on the canonical texts alone, held-out commands fell 0.878 -> 0.794;
    with this view at 0.5 they fell too, docs/experiments.md). Drawn per (seed, sample, step), as the
    other views."""

    def __init__(self, base: Dataset, fraction: float, seed: int, distractors: bool, word_dropout: float = 0.0):
        super().__init__(base)
        self.fraction, self.seed, self.distractors, self.word_dropout = fraction, seed, distractors, word_dropout

    def sample(self, i: int, step: int) -> dict:
        s = dict(sample_at(self.base, i, step))
        rng = np.random.default_rng([self.seed, 1, i, step])
        if rng.random() < self.fraction:
            s["instruction"] = instruction_variant(mode_of(s["instruction"]) == Mode.RETRACT, rng, self.distractors,
                                                   self.word_dropout)
        return s


class _StepKeyed(Dataset):
    """Indexed by (sample, optimizer step), so a view can draw per visit (conditioning)."""

    def __init__(self, base: Dataset):
        self.base = base

    def __len__(self):
        return len(self.base)

    def __getitem__(self, key):
        i, step = key
        return sample_at(self.base, i, step)


def _on(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v for k, v in batch.items()}


def _collate(samples: list[dict]) -> dict:
    out = {}
    for k in samples[0]:
        v = [s[k] for s in samples]
        out[k] = torch.stack(v) if isinstance(v[0], torch.Tensor) else (torch.tensor(v) if k == "mode_bit" else v)
    return out


def batch_indices(n: int, batch: int, seed: int, step: int) -> list[int]:
    """Indices of the batch at optimizer step `step`: epoch-wise permutations of the seed."""
    per_epoch = n // batch
    if per_epoch == 0:
        raise PolicyError(f"the training split has {n} samples, fewer than one batch of {batch}")
    epoch, k = divmod(step, per_epoch)
    perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed * 100_003 + epoch))
    return perm[k * batch:(k + 1) * batch].tolist()


class _Batches(torch.utils.data.Sampler):
    """This process's rows [first, stop) of each optimizer step's batch (all of it alone)."""

    def __init__(self, n, batch, seed, start, stop, rows: tuple[int, int]):
        self.n, self.batch, self.seed, self.start, self.stop = n, batch, seed, start, stop
        self.rows = slice(*rows)

    def __iter__(self):
        for s in range(self.start, self.stop):
            yield [(i, s) for i in batch_indices(self.n, self.batch, self.seed, s)[self.rows]]

    def __len__(self):
        return self.stop - self.start


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up, then cosine to 10 %."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    t = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * min(1.0, t))))


def _datasets(model_cfg: PolicyConfig, cfg: TrainConfig, teacher=None, progress: bool = True):
    loader_cfg = LoaderConfig(horizon=model_cfg.expert.horizon, image_size=model_cfg.backbone.image_size,
                              action_scale=model_cfg.action_scale, proprio=model_cfg.proprio, route=model_cfg.route,
                              keep_failed=not cfg.skip_failed, counterfactual=cfg.counterfactual)
    folders = (cfg.data,) if isinstance(cfg.data, str) else tuple(cfg.data)
    if any(is_lerobot_folder(f) for f in folders):
        if len(folders) > 1:
            raise PolicyError("--data: one LeRobotDataset folder at a time, not mixed with other folders")
        keys = LeRobotKeys(cfg.lerobot_camera, cfg.lerobot_action, cfg.lerobot_prev_action or None)
        train, valid = (LeRobotFolderDataset(folders[0], s, loader_cfg, keys) for s in ("train", "valid"))
    else:
        files = [f for folder in folders for f in find_sessions(folder)]
        train, valid = SessionDataset(files, "train", loader_cfg), SessionDataset(files, "valid", loader_cfg)
    train.warm_cache()
    valid.warm_cache()
    if len(valid) == 0:
        valid = train                 # tiny folders (< 3 episodes) have no validation split
    language = "instruction conditioning" if cfg.stage == "condition" else \
        "--paraphrase-fraction" if cfg.paraphrase_fraction else None
    if language and model_cfg.variant == "modeflag":
        raise PolicyError(f"{language} trains the language interface; modeflag has none")
    if cfg.stage == "condition":
        train = ConditioningView(train, cfg.condition_frames, cfg.anchor_fraction, cfg.seed, cfg.distractors,
                                 cfg.word_dropout)
        valid = ConditioningView(valid, cfg.batch_size * cfg.val_batches, cfg.anchor_fraction, cfg.seed + 1,
                                 cfg.distractors, cfg.word_dropout)
    if cfg.paraphrase_fraction:
        train = ParaphraseView(train, cfg.paraphrase_fraction, cfg.seed, cfg.distractors, cfg.word_dropout)
    if teacher is not None:
        train, valid = TeacherChunks(train, teacher, progress=progress), TeacherChunks(valid, teacher, progress=False)
    if model_cfg.variant == "modeflag":
        train, valid = ModeFlagView(train), ModeFlagView(valid)
    if cfg.mirror:
        train = MirrorView(train, cfg.seed)
    if cfg.color_jitter:
        train = ColorJitterView(train, cfg.seed)
    return train, valid


def _checkpoint_path(out: Path, step: int) -> Path:
    return out / "checkpoints" / f"step_{step:06d}.pt"


def latest_checkpoint(out: Path) -> Path | None:
    found = sorted((out / "checkpoints").glob("step_*.pt"))
    return found[-1] if found else None


def resume(ckpt: Path, model, opt, cfg: RunOptions, model_key: str, model_config: dict) -> int:
    """Load a run's checkpoint into model and optimizer; returns its step. Refuses a run of
    other settings (a setting added since it was saved has its default)."""
    state = torch.load(ckpt, map_location="cpu", weights_only=False)
    saved = state["train_config"]
    same = all(saved.get(k, getattr(type(cfg), k, None)) == v for k, v in asdict(cfg).items()
               if k not in ("out", "device"))      # a run folder may be moved, a run resumed elsewhere
    if not same or state[model_key] != model_config:
        raise PolicyError(f"{ckpt.parents[1]} holds a run with other settings; use another --out to start afresh")
    model.load_state_dict(state["model"])
    opt.load_state_dict(state["optimizer"])
    return state["step"]


def _validate(model, valid, cfg: TrainConfig, step: int, device: torch.device) -> float:
    model.eval()
    total, n = 0.0, 0
    with torch.no_grad():
        for k in range(cfg.val_batches):
            idx = [(k * cfg.batch_size + j) % len(valid) for j in range(cfg.batch_size)]
            batch = _on(_collate([valid[i] for i in idx]), device)
            gen = torch.Generator().manual_seed(10_000 + k)     # the same noise every time: comparable losses
            total += float(model.compute_loss(batch, step, gen)["flow"])
            n += 1
    model.train()
    return total / n


def plot_metrics(csv_path: Path, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    if not rows:
        return
    step = [int(r["step"]) for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(step, [float(r["flow"]) for r in rows], lw=0.6, alpha=0.6, label="train flow loss")
    val = [(int(r["step"]), float(r["val_flow"])) for r in rows if r["val_flow"]]
    if val:
        ax[0].plot(*zip(*val), "o-", label="validation flow loss")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("optimizer step")
    ax[0].legend()
    ax[1].plot(step, [float(r["kl"]) for r in rows], lw=0.6, label="free-bits KL")
    ax[1].set_xlabel("optimizer step")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


METRICS = ["step", "loss", "flow", "kl", "beta", "lr", "samples_per_s", "val_flow"]


def start_metrics(csv_path: Path, start: int, header: list[str] = METRICS) -> None:
    """A fresh CSV, or on resume the rows up to the checkpoint (later ones are redone)."""
    rows = list(csv.reader(csv_path.open()))[1:] if start and csv_path.exists() else []
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(r for r in rows if int(r[0]) <= start)


def train(model_cfg: PolicyConfig, cfg: TrainConfig, init: str | None = None, progress: bool = True,
          command: str = "") -> Path:
    """Train (or resume) into cfg.out; returns the exported policy folder."""
    from endolift.policy.checkpoint import load_policy_model
    from endolift.policy.model import EndoLIFT

    out = Path(cfg.out)
    device = distributed.train_device(cfg.device)
    ranks = distributed.join(device)      # under torchrun: this process of several, each a part of every batch
    rows = ranks.part(cfg.batch_size)
    if ranks.main:
        (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    ranks.barrier()
    torch.manual_seed(cfg.seed)
    history, teacher = [], None
    if cfg.stage == "modeflag":
        if init is None or model_cfg.variant != "modeflag":
            raise PolicyError("--stage modeflag trains the modeflag variant from an EndoLIFT: --variant modeflag --init "
                              "ENDOLIFT_DIR")
        teacher, init_meta = load_policy_model(init)
        if teacher.cfg.variant != "endolift":
            raise PolicyError(f"--init {init} is a {teacher.cfg.variant} policy; ModeFlag starts from an EndoLIFT")
        history = init_meta.get("history", []) + [init_meta.get("command", "")]
        model_cfg = replace(teacher.cfg, variant="modeflag")
        model = EndoLIFT(model_cfg, copy.deepcopy(teacher.backbone))
        # the EndoLIFT's weights; the mode encoder is new (its bit replaces the instruction)
        missing, unexpected = model.load_state_dict(teacher.state_dict(), strict=False)
        if unexpected or any(not k.startswith("expert.mode.") for k in missing):
            raise PolicyError(f"--init {init} does not fit a ModeFlag of its config: {(unexpected or missing)[:3]}")
        teacher.requires_grad_(False)
        model.train()
    elif init is not None:
        model, init_meta = load_policy_model(init)
        history = init_meta.get("history", []) + [init_meta.get("command", "")]
        if model.cfg.variant != model_cfg.variant:
            raise PolicyError(f"--init {init} is a {model.cfg.variant} policy, not {model_cfg.variant}")
        if model_cfg.route and not model.cfg.route:
            model.add_route_input()
        model_cfg = model.cfg
        model.train()
    else:
        model = EndoLIFT(model_cfg).train()
    model.to(device)                      # built on the CPU: the same initial weights on any device
    if cfg.stage == "modeflag":
        # the paper's protocol: the LoRA (and the whole backbone) fixed; mode encoder and expert learn
        for name, p in model.named_parameters():
            p.requires_grad_(name.startswith("expert."))
    elif cfg.stage == "condition":
        # only the language adapters learn: with the vision tower and the expert free, 1,200
        # frames are few enough to be memorized, and the policy learns to ignore the text
        for name, p in model.named_parameters():
            p.requires_grad_("lora_" in name)
    elif cfg.train_language:
        if model_cfg.backbone.weights is not None:
            raise PolicyError("--train-language is for the random-init language model; pretrained weights stay "
                              "frozen under their LoRA")
        # a random-init stand-in has nothing to keep, and frozen it dilutes the few text
        # tokens into the image tokens (their states barely differ between instructions)
        for p in model.backbone.vlm.base_model.model.model.language_model.parameters():
            p.requires_grad_(True)
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    train_set, valid_set = _datasets(model_cfg, cfg, teacher, progress and ranks.main)
    if cfg.epochs > 0:
        cfg = replace(cfg, steps=math.ceil(cfg.epochs * len(train_set) / cfg.batch_size))
    start = 0
    ckpt = latest_checkpoint(out)
    if ckpt is not None:                  # resume exactly where the last checkpoint left off
        start = resume(ckpt, model, opt, cfg, "policy_config", model_cfg.to_dict())
    csv_path = out / "metrics.csv"
    if ranks.main:
        (out / "run.json").write_text(json.dumps({"train_config": asdict(cfg), "policy_config": model_cfg.to_dict(),
                                                  "command": command, "train_samples": len(train_set),
                                                  "processes": ranks.world, "device": str(device)}, indent=2))
        start_metrics(csv_path, start)
    batches = _Batches(len(train_set), cfg.batch_size, cfg.seed, start, cfg.steps, rows)
    loader = DataLoader(_StepKeyed(train_set), batch_sampler=batches, collate_fn=_collate,
                        num_workers=cfg.loader_workers, prefetch_factor=4 if cfg.loader_workers else None,
                        pin_memory=device.type == "cuda")
    # several processes: DDP averages the gradients of the parts; each part's loss is its
    # share of the global batch's, so the world's losses add up to the one process's
    net = model if ranks.world == 1 else DistributedDataParallel(
        model, device_ids=[device.index] if device.type == "cuda" else None, find_unused_parameters=True)
    bar = tqdm(total=cfg.steps, initial=start, desc=f"train {model_cfg.variant} ({cfg.stage})", unit="step",
               disable=not (progress and ranks.main))
    t_last, step = time.perf_counter(), start
    try:
        for batch in loader:
            batch = _on(batch, device)
            for g in opt.param_groups:
                g["lr"] = lr_at(step, cfg)
            gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + step)
            share = None if ranks.world == 1 else (rows[0], cfg.batch_size, ranks.sum(batch["action_mask"].sum()))
            losses = net(batch, step, gen, cfg.prior_fraction, share)
            opt.zero_grad(set_to_none=True)
            (losses["loss"] * ranks.world).backward()       # DDP divides the gradients' sum by the world
            loss_value, flow, kl = (ranks.sum(losses[k]) for k in ("loss", "flow", "kl"))
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            step += 1
            now = time.perf_counter()
            sps = cfg.batch_size / max(now - t_last, 1e-9)
            t_last = now
            if not ranks.main:
                continue
            val = _validate(model, valid_set, cfg, step, device) if step % cfg.val_every == 0 or step == cfg.steps else None
            with csv_path.open("a", newline="") as f:
                csv.writer(f).writerow([step, f"{loss_value:.6f}", f"{flow:.6f}", f"{kl:.6f}", f"{losses['beta']:.2e}",
                                        f"{lr_at(step - 1, cfg):.2e}", f"{sps:.1f}",
                                        "" if val is None else f"{val:.6f}"])
            bar.update(1)
            bar.set_postfix(flow=f"{flow:.3f}", sps=f"{sps:.0f}", **({"val": f"{val:.3f}"} if val is not None else {}))
            if step % cfg.ckpt_every == 0 or step == cfg.steps:
                torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                            "train_config": asdict(cfg), "policy_config": model_cfg.to_dict()},
                           _checkpoint_path(out, step))
                for old in sorted((out / "checkpoints").glob("step_*.pt"))[:-2]:     # keep the last two
                    old.unlink()
                plot_metrics(csv_path, out / "metrics.png")
    finally:
        bar.close()
    meta = {"command": command, "history": history, "stage": cfg.stage, "steps": step, "data": str(cfg.data),
            "seed": cfg.seed, "train_config": asdict(cfg), "init": init, "processes": ranks.world}
    folder = save_policy(model, out / "policy", meta) if ranks.main else out / "policy"
    ranks.barrier()
    distributed.leave(ranks)
    return folder
