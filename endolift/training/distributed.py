"""Training across processes under torchrun (torch.distributed): which process this is,
its part of each global batch, and sums over all of them.

    torchrun --nproc-per-node 2 -m endolift.cli train --data DIR --out RUN

Without torchrun (no WORLD_SIZE in the environment) it is the one process of a world of
one and nothing is initialised. The trainer runs on CPUs, so the processes talk over
gloo (NCCL needs the model and batches on GPUs, which the trainer does not place yet)."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from endolift.errors import PolicyError


@dataclass(frozen=True)
class Ranks:
    rank: int = 0
    world: int = 1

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
        t = torch.as_tensor(value, dtype=torch.float64).detach().clone().reshape(1)
        dist.all_reduce(t)
        return float(t.item())

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()


def join() -> Ranks:
    """The process group torchrun started this process in (a world of one without it)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return Ranks()
    if not dist.is_initialized():
        dist.init_process_group("gloo")
    return Ranks(dist.get_rank(), dist.get_world_size())


def leave(ranks: Ranks) -> None:
    if ranks.world > 1 and dist.is_initialized():
        dist.destroy_process_group()
