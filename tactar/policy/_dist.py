"""Training on several processes: ``torchrun --nproc-per-node N -m tactar train ...``.

torchrun sets ``WORLD_SIZE`` / ``RANK`` / ``LOCAL_RANK``; each process then takes its part
of every batch and DistributedDataParallel averages the gradients (gloo on the CPU, nccl on
GPUs). The random draws of a step (which windows, the diffusion noise and steps, the
tokenizer's latent noise) are made for the whole batch in every process from the same
seed and sliced, and each process weights its part by its share of the batch, so N
processes compute exactly the step one process would: the same checkpoint, up to the
order of floating-point sums.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn


@dataclass(frozen=True)
class Dist:
    """This process's place in the run (``world == 1``: a plain single-process run)."""

    world: int = 1
    rank: int = 0
    device: str = "cpu"

    @property
    def main(self) -> bool:
        """The process that writes files and shows progress."""
        return self.rank == 0

    @property
    def active(self) -> bool:
        return self.world > 1

    def part(self, n: int) -> slice:
        """This process's rows of a batch of ``n``."""
        bounds = np.linspace(0, n, self.world + 1).round().astype(int)
        return slice(int(bounds[self.rank]), int(bounds[self.rank + 1]))

    def wrap(self, module: nn.Module) -> nn.Module:
        """``module`` as this process trains it (DDP when distributed)."""
        if not self.active:
            return module
        from torch.nn.parallel import DistributedDataParallel

        ids = [int(self.device.split(":")[1])] if self.device.startswith("cuda:") else None
        return DistributedDataParallel(module, device_ids=ids)

    def sum(self, value: Tensor) -> Tensor:
        """``value`` summed over the processes (itself when single), out of the graph."""
        value = value.detach()
        if self.active:
            value = value.clone()
            torch.distributed.all_reduce(value)
        return value

    def barrier(self) -> None:
        if self.active:
            torch.distributed.barrier()

    def close(self) -> None:
        if self.active and torch.distributed.is_initialized():
            torch.distributed.destroy_process_group()


def init_dist(device: str) -> Dist:
    """Join the torchrun run this process belongs to (from its environment), if any."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Dist(device=device)
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device.startswith("cuda"):
        device = f"cuda:{local}"
        torch.cuda.set_device(local)
        backend = "nccl"
    else:
        backend = "gloo"  # N processes share the machine's cores: do not oversubscribe them
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // world))
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend=backend)
    return Dist(world=world, rank=rank, device=device)
