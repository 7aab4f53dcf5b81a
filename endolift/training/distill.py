"""Distillation: a smaller action expert that reproduces a trained policy's chunks.

The student keeps the teacher's backbone (frozen: the same prefix P_t) and gets an
action expert of the same architecture at a smaller width and depth, so a chunk fits in
one 20 Hz control step on one CPU core. The teacher labels frames of recorded sessions,
each under both instructions (the runtime plans the active and the standby mode in one
batch), shown canonically or as a training paraphrase: for a draw (x_1, z) it integrates
its 20 Euler steps to a chunk A. The student learns the straight path between them
(rectified-flow "reflow"): x_tau = (1 - tau) A + tau x_1, velocity target x_1 - A, with
the same z, so integrating its own 20 Euler steps from x_1 lands on the teacher's A.

    label_frames -> (prefix, state, x_1, z, A) per item, held in memory
    distill      -> the student trained on the train episodes' items; validation: its
                    20-step chunk against the teacher's, per channel, on the frames of
                    the held-out ("valid") episodes"""

from __future__ import annotations

import copy
import csv
import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from endolift.errors import PolicyError
from endolift.policy import losses
from endolift.policy.checkpoint import load_policy_model, save_policy
from endolift.policy.model import EndoLIFT
from endolift.policy.paraphrases import instruction_variant
from endolift.training.data import LoaderConfig, SessionDataset, find_sessions, sample_at
from endolift.training.mirror import MirrorView
from endolift.training.trainer import batch_indices, lr_at     # lr_at reads lr, warmup_steps, steps
from teleop.instructions import CANONICAL
from twin.flags import option


@dataclass(frozen=True)
class DistillConfig:
    teacher: str                      # policy folder
    data: tuple[str, ...]             # folders of session files whose frames the teacher labels
    out: str
    width: int = option(64, "the student action expert's width")
    depth: int = option(2, "its blocks")
    heads: int = option(2, "its attention heads")
    frames: int = option(8000, "frames drawn from the train split, each labelled under both instructions")
    paraphrase_fraction: float = option(0.5, "share of labels under a training paraphrase instead of the "
                                             "canonical instruction")
    distractors: bool = True          # paraphrases as the teacher's last fine-tune showed them
    word_dropout: float = 0.2
    mirror: bool = True               # frames mirrored at random (the teacher trained on mirrored samples)
    steps: int = option(4000, "optimizer steps")
    batch_size: int = option(64, "items per step")
    lr: float = option(1e-3, "peak learning rate")
    warmup_steps: int = 100
    weight_decay: float = 0.01
    label_batch: int = 64             # items the teacher labels per forward pass
    val_frames: int = 256             # frames of the held-out ("valid") episodes, each under both instructions
    val_every: int = 500
    seed: int = option(0, "the frames drawn and every noise draw")

    def __post_init__(self):
        if min(self.width, self.depth, self.heads, self.frames, self.val_frames, self.steps, self.batch_size) < 1:
            raise PolicyError("distill: width, depth, heads, frames, steps and batch size must be positive")
        if self.width % self.heads:
            raise PolicyError(f"distill: the width {self.width} must be a multiple of the heads {self.heads}")
        if not 0.0 <= self.paraphrase_fraction <= 1.0:
            raise PolicyError(f"--paraphrase-fraction must be between 0 and 1, got {self.paraphrase_fraction}")


def student_of(teacher: EndoLIFT, cfg: DistillConfig) -> EndoLIFT:
    """The teacher's backbone (a copy, frozen) under a fresh, smaller action expert."""
    expert = replace(teacher.cfg.expert, width=cfg.width, depth=cfg.depth, heads=cfg.heads)
    student = EndoLIFT(replace(teacher.cfg, expert=expert), copy.deepcopy(teacher.backbone))
    student.backbone.requires_grad_(False)
    return student


def labelled_view(cfg: DistillConfig, model_cfg, split: str = "train") -> torch.utils.data.Dataset:
    """The sessions' frames of one episode split as the teacher saw them in training."""
    loader_cfg = LoaderConfig(horizon=model_cfg.expert.horizon, image_size=model_cfg.backbone.image_size,
                              action_scale=model_cfg.action_scale, proprio=model_cfg.proprio, route=model_cfg.route)
    files = [f for folder in cfg.data for f in find_sessions(folder)]
    if not files:
        raise PolicyError(f"no session files under {', '.join(cfg.data)}")
    data = SessionDataset(files, split, loader_cfg)
    if len(data) == 0:
        raise PolicyError(f"distill: the sessions' {split!r} split has no episodes ({len(files)} files); record more "
                          "episodes")
    data.warm_cache()
    return MirrorView(data, cfg.seed) if cfg.mirror else data


def _instructions(cfg: DistillConfig, rng: np.random.Generator) -> list[tuple[bool, str]]:
    """Both modes (retract?, text) for one frame, each text canonical or a paraphrase."""
    return [(retract, instruction_variant(retract, rng, cfg.distractors, cfg.word_dropout)
             if rng.random() < cfg.paraphrase_fraction else CANONICAL[int(retract)]) for retract in (False, True)]


@torch.no_grad()         # not inference_mode: the student trains on these tensors
def label_frames(teacher: EndoLIFT, data, cfg: DistillConfig, frames: int, seed: int,
                 progress: bool = True) -> list[dict]:
    """Teacher chunks for `frames` frames of `data` (drawn by `seed`), each under both
    instructions: per item the backbone's prefix (its valid tokens only), the state, the
    draw (x_1, z) and the chunk A the teacher integrates from it."""
    rng = np.random.default_rng(seed)
    picked = rng.choice(len(data), size=min(frames, len(data)), replace=False)
    requests = [(int(i), retract, text) for i in picked for retract, text in _instructions(cfg, rng)]
    gen = torch.Generator().manual_seed(seed)
    ec = teacher.cfg.expert
    items = []
    bar = tqdm(total=len(requests), desc="teacher labels", unit="item", disable=not progress)
    for start in range(0, len(requests), cfg.label_batch):
        part = requests[start:start + cfg.label_batch]
        samples = [sample_at(data, i, 0) for i, _, _ in part]
        texts = [text for _, _, text in part]
        images = torch.stack([s["image"] for s in samples])
        state = torch.stack([s["state"] for s in samples]).float()
        ids, mask = teacher.backbone.tokenize(texts)
        prefix = teacher.backbone(images, ids, mask)
        encoded = teacher.expert.encode_prefix(prefix, mask)
        b = len(part)
        x1 = torch.randn((b, ec.horizon, ec.action_dim), generator=gen)
        z = torch.randn((b, ec.latent_dim), generator=gen) if ec.latent_dim > 0 else None
        chunk = teacher.chunk_from(encoded, state, x1, z)
        for k in range(b):
            n = int(mask[k].sum())
            items.append({"frame": part[k][0], "prefix": prefix[k, :n].clone(), "state": state[k], "x1": x1[k],
                          "z": None if z is None else z[k], "chunk": chunk[k], "retract": part[k][1],
                          "instruction": texts[k]})
        bar.update(b)
    bar.close()
    return items


def _collate(items: list[dict]) -> dict:
    """Right-padded prefixes and their mask, and the rest stacked."""
    n = max(len(it["prefix"]) for it in items)
    prefix = torch.zeros((len(items), n, items[0]["prefix"].shape[-1]))
    mask = torch.zeros((len(items), n), dtype=torch.long)
    for k, it in enumerate(items):
        prefix[k, :len(it["prefix"])] = it["prefix"]
        mask[k, :len(it["prefix"])] = 1
    out = {"prefix": prefix, "mask": mask}
    for key in ("state", "x1", "chunk"):
        out[key] = torch.stack([it[key] for it in items])
    out["z"] = None if items[0]["z"] is None else torch.stack([it["z"] for it in items])
    return out


def reflow_loss(student: EndoLIFT, batch: dict, generator: torch.Generator) -> torch.Tensor:
    """The student's velocity on the straight path from the teacher's draw x_1 to its
    chunk A, at tau ~ U(0, 1), against x_1 - A."""
    encoded = student.expert.encode_prefix(batch["prefix"], batch["mask"])
    tau = torch.rand(batch["x1"].shape[0], generator=generator)
    x_tau, u = losses.flow_path(batch["chunk"], batch["x1"], tau)
    v = student.expert.velocity(encoded, batch["state"], x_tau, tau, batch["z"])
    return losses.flow_loss(v, u, torch.ones(u.shape[:2], dtype=torch.bool))


@torch.inference_mode()
def chunk_error(student: EndoLIFT, items: list[dict], execute_steps: int = 8) -> dict:
    """The student's 20-step chunk from each item's x_1 and z against the teacher's, in
    normalized units (1 = the action scale): RMS per channel over the steps the runtime
    executes (the first `execute_steps`) and over the whole chunk."""
    errs = []
    for start in range(0, len(items), 128):
        batch = _collate(items[start:start + 128])
        encoded = student.expert.encode_prefix(batch["prefix"], batch["mask"])
        chunk = student.chunk_from(encoded, batch["state"], batch["x1"], batch["z"])
        errs.append((chunk.clamp(-1, 1) - batch["chunk"].clamp(-1, 1)).numpy())
    e = np.concatenate(errs)
    rms = lambda a: [round(float(v), 4) for v in np.sqrt((a ** 2).mean(axis=(0, 1)))]      # noqa: E731
    return {"executed_rms": rms(e[:, :execute_steps]), "chunk_rms": rms(e), "items": len(e)}


def plot_distill(csv_path: Path, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot([int(r["step"]) for r in rows], [float(r["loss"]) for r in rows], lw=0.6, label="reflow loss")
    ax[0].set_yscale("log")
    ax[0].set_xlabel("optimizer step")
    ax[0].legend()
    val = [r for r in rows if r["val_executed_rms"]]
    for c, name in enumerate(("a_fwd", "a_ud", "a_lr")):
        ax[1].plot([int(r["step"]) for r in val], [json.loads(r["val_executed_rms"])[c] for r in val], "o-",
                   label=name)
    ax[1].set_xlabel("optimizer step")
    ax[1].set_ylabel("executed steps: RMS from the teacher")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def distill(cfg: DistillConfig, progress: bool = True, command: str = "") -> dict:
    """Label, train the student, save it as a policy folder under cfg.out; returns the report."""
    t0 = time.perf_counter()
    teacher, teacher_meta = load_policy_model(cfg.teacher)
    if teacher.cfg.backbone.weights is not None:
        raise PolicyError("distill: the paper preset's teacher keeps its backbone in its weights folder; distil a "
                          "CPU-preset policy")
    if teacher.expert.mode is not None:
        raise PolicyError("distill: a modeflag teacher takes its mode as a bit, not as text; distil an endolift or "
                          "no-vtl policy")
    views = [labelled_view(cfg, teacher.cfg, split) for split in ("train", "valid")]    # bad data fails here,
    out = Path(cfg.out)                                                                 # before anything is written
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    train = label_frames(teacher, views[0], cfg, cfg.frames, cfg.seed, progress)
    valid = label_frames(teacher, views[1], cfg, cfg.val_frames, cfg.seed + 1, progress)
    if len(train) < cfg.batch_size:
        raise PolicyError(f"distill: {len(train)} labelled items are too few for a batch of {cfg.batch_size}")
    label_s = time.perf_counter() - t0
    student = student_of(teacher, cfg).train()
    params = [p for p in student.expert.parameters()]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    csv_path = out / "metrics.csv"
    with csv_path.open("w", newline="") as f:
        csv.writer(f).writerow(["step", "loss", "lr", "val_executed_rms", "val_chunk_rms"])
    bar = tqdm(total=cfg.steps, desc=f"distil {cfg.width}x{cfg.depth}", unit="step", disable=not progress)
    val = None
    for step in range(cfg.steps):
        for g in opt.param_groups:
            g["lr"] = lr_at(step, cfg)
        batch = _collate([train[i] for i in batch_indices(len(train), cfg.batch_size, cfg.seed, step)])
        loss = reflow_loss(student, batch, torch.Generator().manual_seed(cfg.seed * 1_000_003 + step))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        loss = float(loss.detach())
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        val = chunk_error(student.eval(), valid) if (step + 1) % cfg.val_every == 0 or step + 1 == cfg.steps \
            else None
        student.train()
        with csv_path.open("a", newline="") as f:
            csv.writer(f).writerow([step + 1, f"{loss:.6f}", f"{lr_at(step, cfg):.2e}",
                                    json.dumps(val["executed_rms"]) if val else "",
                                    json.dumps(val["chunk_rms"]) if val else ""])
        bar.update(1)
        bar.set_postfix(loss=f"{loss:.4f}", **({"val": str(val["executed_rms"])} if val else {}))
    bar.close()
    plot_distill(csv_path, out / "metrics.png")
    report = {"teacher": cfg.teacher, "student_expert": asdict(student.cfg.expert),
              "labelled_items": {"train": len(train), "valid": len(valid)},
              "validation": val, "label_s": round(label_s), "wall_s": round(time.perf_counter() - t0),
              "expert_parameters": {"teacher": sum(p.numel() for p in teacher.expert.parameters()),
                                    "student": sum(p.numel() for p in student.expert.parameters())}}
    meta = {"command": command, "history": teacher_meta.get("history", []) + [teacher_meta.get("command", "")],
            "distilled_from": cfg.teacher, "distill_config": {**asdict(cfg), "data": list(cfg.data)},
            "distill_report": report}
    report["policy"] = str(save_policy(student.eval(), out / "policy", meta))
    report["metrics"], report["plot"] = str(csv_path), str(out / "metrics.png")
    return report
