"""Training a baseline of `endolift.baselines` (`endolift-twin baseline train`) on the sessions EndoLIFT trains on,
with its split (90/5/5, seed 42), its samples (`SampleOptions`: counterfactual labels,
mirroring, failed demonstrations left out), its batch order and learning-rate schedule
(`endolift.training.trainer.batch_indices`, `lr_at`), on the paper's inputs (frame,
instruction, previous action). The budget is given in optimizer steps at a batch size,
the same numbers as the EndoLIFT run it is compared with. A killed run resumes from its
last checkpoint; metrics go to metrics.csv and metrics.png."""

from __future__ import annotations

import csv
import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from endolift.baselines.checkpoint import save_baseline
from endolift.baselines.model import BaselineConfig, BaselineModel
from endolift.errors import PolicyError
from endolift.training.data import LoaderConfig, SessionDataset, find_sessions
from endolift.training.mirror import MirrorView
from endolift.training.trainer import (RunOptions, _Batches, _collate, _StepKeyed, latest_checkpoint, lr_at,
                                       resume, start_metrics)


@dataclass(frozen=True, kw_only=True)
class BaselineTrainConfig(RunOptions):
    def __post_init__(self):
        super().__post_init__()
        if self.prior_fraction or self.train_language or self.paraphrase_fraction or self.color_jitter:
            raise PolicyError("a baseline takes --counterfactual, --mirror and --skip-failed of the sample options; "
                              "the others are EndoLIFT's")


def _datasets(model_cfg: BaselineConfig, cfg: BaselineTrainConfig):
    loader_cfg = LoaderConfig(horizon=model_cfg.head.horizon, image_size=model_cfg.image_size,
                              action_scale=model_cfg.action_scale, keep_failed=not cfg.skip_failed,
                              counterfactual=cfg.counterfactual)
    files = [f for folder in ((cfg.data,) if isinstance(cfg.data, str) else cfg.data) for f in find_sessions(folder)]
    train, valid = SessionDataset(files, "train", loader_cfg), SessionDataset(files, "valid", loader_cfg)
    train.warm_cache()
    valid.warm_cache()
    if len(valid) == 0:
        valid = train
    return (MirrorView(train, cfg.seed) if cfg.mirror else train), valid


def _validate(model, valid, cfg) -> float:
    model.eval()
    total = 0.0
    with torch.no_grad():
        for k in range(cfg.val_batches):
            idx = [(k * cfg.batch_size + j) % len(valid) for j in range(cfg.batch_size)]
            total += float(model.compute_loss(_collate([valid[i] for i in idx]), torch.Generator().manual_seed(10_000 + k)))
    model.train()
    return total / cfg.val_batches


def _plot(csv_path: Path, png: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = list(csv.DictReader(csv_path.open()))
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot([int(r["step"]) for r in rows], [float(r["loss"]) for r in rows], lw=0.6, alpha=0.6, label="train loss")
    val = [(int(r["step"]), float(r["val_loss"])) for r in rows if r["val_loss"]]
    if val:
        ax.plot(*zip(*val), "o-", label="validation loss")
    ax.set_yscale("log")
    ax.set_xlabel("optimizer step")
    ax.legend()
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def train_baseline(model_cfg: BaselineConfig, cfg: BaselineTrainConfig, progress: bool = True,
                   command: str = "") -> Path:
    """Train (or resume) into cfg.out; returns the exported baseline folder."""
    out = Path(cfg.out)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    model = BaselineModel(model_cfg).train()
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    start = 0
    if (ckpt := latest_checkpoint(out)) is not None:
        start = resume(ckpt, model, opt, cfg, "baseline_config", model_cfg.to_dict())
    train_set, valid_set = _datasets(model_cfg, cfg)
    csv_path = out / "metrics.csv"
    start_metrics(csv_path, start, ["step", "loss", "lr", "samples_per_s", "val_loss"])
    (out / "run.json").write_text(json.dumps({"train_config": asdict(cfg), "baseline_config": model_cfg.to_dict(),
                                              "command": command, "train_samples": len(train_set)}, indent=2))
    batches = _Batches(len(train_set), cfg.batch_size, cfg.seed, start, cfg.steps, (0, cfg.batch_size))
    loader = DataLoader(_StepKeyed(train_set), batch_sampler=batches, collate_fn=_collate,
                        num_workers=cfg.loader_workers, prefetch_factor=4 if cfg.loader_workers else None)
    bar = tqdm(total=cfg.steps, initial=start, desc=f"train {model_cfg.method}", unit="step", disable=not progress)
    t_last, step, t0 = time.perf_counter(), start, time.perf_counter()
    try:
        for batch in loader:
            for g in opt.param_groups:
                g["lr"] = lr_at(step, cfg)
            loss = model.compute_loss(batch, torch.Generator().manual_seed(cfg.seed * 1_000_003 + step))
            value = float(loss.detach())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, 1.0)
            opt.step()
            step += 1
            now = time.perf_counter()
            sps, t_last = cfg.batch_size / max(now - t_last, 1e-9), now
            val = _validate(model, valid_set, cfg) if step % cfg.val_every == 0 or step == cfg.steps else None
            with csv_path.open("a", newline="") as f:
                csv.writer(f).writerow([step, f"{value:.6f}", f"{lr_at(step - 1, cfg):.2e}", f"{sps:.1f}",
                                        "" if val is None else f"{val:.6f}"])
            bar.update(1)
            bar.set_postfix(loss=f"{value:.4f}", **({"val": f"{val:.4f}"} if val is not None else {}))
            if step % cfg.ckpt_every == 0 or step == cfg.steps:
                torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "step": step,
                            "train_config": asdict(cfg), "baseline_config": model_cfg.to_dict()},
                           out / "checkpoints" / f"step_{step:06d}.pt")
                for old in sorted((out / "checkpoints").glob("step_*.pt"))[:-2]:
                    old.unlink()
                _plot(csv_path, out / "metrics.png")
    finally:
        bar.close()
    meta = {"command": command, "method": model_cfg.method, "steps": step, "data": cfg.data, "seed": cfg.seed,
            "train_config": asdict(cfg), "wall_s_this_run": round(time.perf_counter() - t0, 1),
            "note": "a stand-in with the paper's design at a CPU size, trained from random init: not the pretrained "
                    "representation of its encoder"}
    return save_baseline(model.eval(), out / "policy", meta)
