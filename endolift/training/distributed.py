"""Training across processes under torchrun (torch.distributed): which process this is,
its part of each global batch, and sums over all of them.

    torchrun --nproc-per-node 2 -m endolift.cli train --data DIR --out RUN

Without torchrun (no WORLD_SIZE in the environment) it is the one process of a world of
one and nothing is initialised. Each process trains on its own GPU where torch sees CUDA
(torchrun's LOCAL_RANK picks it) and the processes talk over NCCL; on CPUs, over gloo."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from endolift.errors import PolicyError


DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class Ranks:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")     # where this process's model, batches and sums live

    @property
    def main(self) -> bool:
        """The process that writes checkpoints, metrics and the policy."""
        return self.rank == 0

    def part(self, batch_size: int) -> tuple[int, int]:
        """This process's rows [first, stop) of a global batch."""
        if batch_size % self.world:
            raise PolicyError(f"--batch-size {batch_size} does not split evenly over {self.world} processes")
        n = batch_size // self.world
        return self.rank * n, (self.rank + 1) * n

    def sum(self, value: float | torch.Tensor) -> float:
        """`value` summed over all processes."""
        if self.world == 1:
            return float(value)
        t = torch.as_tensor(value, dtype=torch.float64, device=self.device).detach().clone().reshape(1)
        dist.all_reduce(t)
        return float(t.item())

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()


def train_device(setting: str = "auto") -> torch.device:
    """This process's device: "auto" its GPU where torch sees CUDA (LOCAL_RANK under
    torchrun, one GPU per process), else the CPU; "cpu" the CPU; "cuda" a GPU or an error."""
    if setting not in DEVICES:
        raise PolicyError(f"--device {setting!r} is not one of {', '.join(DEVICES)}")
    cuda = torch.cuda.is_available()
    if setting == "cuda" and not cuda:
        raise PolicyError("--device cuda: torch sees no CUDA GPU on this machine")
    if setting == "cpu" or not cuda:
        return torch.device("cpu")
    local, visible = int(os.environ.get("LOCAL_RANK", "0")), torch.cuda.device_count()
    if local >= visible:
        raise PolicyError(f"process {local} of this node has no GPU of its own ({visible} visible): start at most "
                          f"{visible} per node (--nproc-per-node)")
    return torch.device("cuda", local)


def join(device: torch.device = torch.device("cpu")) -> Ranks:
    """The process group torchrun started this process in (a world of one without it),
    over NCCL when `device` is a GPU, else gloo."""
    if device.type == "cuda":
        torch.cuda.set_device(device)
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Ranks(device=device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return Ranks(dist.get_rank(), dist.get_world_size(), device)


def leave(ranks: Ranks) -> None:
    if ranks.world > 1 and dist.is_initialized():
        dist.destroy_process_group()
