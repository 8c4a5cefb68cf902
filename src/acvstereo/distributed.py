"""Processes working together under ``torchrun``: environment, process group, sharding, gathering.

``torchrun --nproc_per_node=N [--nnodes=M --rdzv-endpoint=HOST:PORT] -m acvstereo train|predict|evaluate ...``
sets ``RANK``/``WORLD_SIZE``/``LOCAL_RANK``/``MASTER_ADDR``/``MASTER_PORT``; the process group is then
initialised from that environment (``env://``): gloo on the CPU, nccl on CUDA. Without those
variables everything runs in one process and the helpers are no-ops.
"""
from __future__ import annotations

import itertools
import os
from dataclasses import dataclass
from typing import Any, Iterable, Iterator, TypeVar

import torch
import torch.distributed as dist

__all__ = [
    "DistributedContext",
    "init_distributed",
    "init_inference",
    "shutdown_distributed",
    "all_reduce_sum",
    "barrier",
    "gather_objects",
    "shard",
    "shard_size",
]

T = TypeVar("T")


@dataclass(frozen=True)
class DistributedContext:
    """Where this process stands: its rank, the world size and its device."""

    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def is_main(self) -> bool:
        """Only the main process (rank 0) writes logs and checkpoints."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def _pick_device(preference: str, local_rank: int) -> torch.device:
    use_cuda = preference == "cuda" or (preference == "auto" and torch.cuda.is_available())
    if not use_cuda:
        return torch.device("cpu")
    torch.cuda.set_device(local_rank)
    return torch.device("cuda", local_rank)


def init_distributed(device: str = "auto") -> DistributedContext:
    """Join the process group described by torchrun's environment (or run alone without one)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    chosen = _pick_device(device, local_rank)
    if world_size > 1 and not dist.is_initialized():
        backend = "nccl" if chosen.type == "cuda" else "gloo"
        dist.init_process_group(backend=backend, init_method="env://", rank=rank, world_size=world_size)
    return DistributedContext(rank, local_rank, world_size, chosen)


def init_inference(device: str) -> tuple[DistributedContext, str]:
    """Join torchrun's process group for inference (one process without torchrun): ``(context, the
    device this process runs on)``. Under torchrun, ``cuda`` means this rank's GPU, ``cuda:LOCAL_RANK``;
    the processes talk over gloo unless they run on CUDA."""
    if int(os.environ.get("WORLD_SIZE", "1")) == 1:
        return DistributedContext(), device
    # Without CUDA, "cuda" is left for the predictor to refuse with its own message.
    context = init_distributed("cuda" if device == "cuda" and torch.cuda.is_available() else "cpu")
    return context, str(context.device) if context.device.type == "cuda" else device


def shutdown_distributed() -> None:
    """Leave the process group if this process joined one."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def all_reduce_sum(tensor: torch.Tensor, context: DistributedContext) -> torch.Tensor:
    """Sum ``tensor`` over all processes (in place) and return it."""
    if context.distributed:
        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def gather_objects(obj: Any, context: DistributedContext) -> list[Any]:
    """Every process's ``obj`` (picklable), in rank order, on every process."""
    if not context.distributed:
        return [obj]
    gathered: list[Any] = [None] * context.world_size
    dist.all_gather_object(gathered, obj)
    return gathered


def barrier(context: DistributedContext) -> None:
    """Wait for every process (no-op in a single process)."""
    if context.distributed:
        dist.barrier()


def shard(items: Iterable[T], context: DistributedContext) -> Iterator[T]:
    """This process's share of ``items``: every ``world_size``-th one from position ``rank`` (each
    item goes to exactly one process; neighbours, often alike in size, go to different ones)."""
    return itertools.islice(items, context.rank, None, context.world_size)


def shard_size(count: int, context: DistributedContext) -> int:
    """How many of ``count`` items :func:`shard` gives this process."""
    return len(range(context.rank, count, context.world_size))
