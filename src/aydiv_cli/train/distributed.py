"""Multi-process runs through PyTorch's own runtime (`torchrun`), and the single-process case.

    torchrun --nproc_per_node 4 -m aydiv_cli train --preset waymo --out runs/w   # one node
    torchrun --nnodes 2 --node_rank R --master_addr HOST --nproc_per_node 8 -m aydiv_cli train ...

`torchrun` sets RANK / WORLD_SIZE / LOCAL_RANK / MASTER_ADDR / MASTER_PORT; when WORLD_SIZE
is above 1 the process group is initialised from them (NCCL on CUDA, gloo on CPU). Rank 0
alone logs, shows progress, writes checkpoints and evaluates; every rank computes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

import torch
import torch.distributed as dist

from aydiv_cli.device import resolve_device


@dataclass
class DistContext:
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    initialised_here: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1

    def barrier(self) -> None:
        if self.distributed:
            dist.barrier()

    def all_flags(self, *flags: bool) -> list[bool]:
        """Logical AND of each flag over all processes (one collective)."""
        if not self.distributed:
            return [bool(f) for f in flags]
        t = torch.tensor([1.0 if f else 0.0 for f in flags], device=self._comm_device())
        dist.all_reduce(t, op=dist.ReduceOp.MIN)
        return [bool(v > 0.5) for v in t.tolist()]

    def any_flag(self, flag: bool) -> bool:
        return not self.all_flags(not flag)[0]

    def gather_objects(self, obj) -> list:
        """Every process's `obj`, in rank order (on every rank)."""
        if not self.distributed:
            return [obj]
        out = [None] * self.world
        dist.all_gather_object(out, obj)
        return out

    def broadcast_object(self, obj):
        if not self.distributed:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def _comm_device(self) -> torch.device:
        return self.device if dist.get_backend() == "nccl" else torch.device("cpu")

    def close(self) -> None:
        if self.initialised_here and dist.is_initialized():
            dist.destroy_process_group()


def init_distributed(device_name: str = "auto") -> DistContext:
    """The process group from torchrun's environment, or a single-process context."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_name, local_rank)
    if world <= 1:
        return DistContext(device=device)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    here = False
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        dist.init_process_group(backend, timeout=timedelta(minutes=30))
        here = True
    return DistContext(rank, world, local_rank, device, here)
