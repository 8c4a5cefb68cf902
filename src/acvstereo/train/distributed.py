"""Data-parallel training: DDP wrapping and a sampler that resumes mid-epoch (the process group
itself: :mod:`acvstereo.distributed`)."""
from __future__ import annotations

from typing import Iterator

from torch import nn
from torch.utils.data import DistributedSampler

from ..distributed import DistributedContext

__all__ = ["wrap_model", "unwrap_model", "ResumableDistributedSampler"]


def wrap_model(model: nn.Module, context: DistributedContext, *, sync_bn: bool = False) -> nn.Module:
    """The model for training: DDP across processes (optionally with SyncBatchNorm), else itself.

    ``find_unused_parameters`` is needed because stages leave parts of the network without a
    gradient (attention-only, frozen attention, and the BatchNorm that Fast-ACVNet's ``BasicConv``
    owns without using).
    """
    if not context.distributed:
        return model
    if sync_bn:
        model = nn.SyncBatchNorm.convert_sync_batchnorm(model)
    device_ids = [context.device.index] if context.device.type == "cuda" else None
    return nn.parallel.DistributedDataParallel(model, device_ids=device_ids, find_unused_parameters=True)


def unwrap_model(model: nn.Module) -> nn.Module:
    """The bare model inside a DDP wrapper (what checkpoints store)."""
    return model.module if isinstance(model, nn.parallel.DistributedDataParallel) else model



class ResumableDistributedSampler(DistributedSampler):
    """:class:`~torch.utils.data.DistributedSampler` that can start mid-epoch.

    The epoch's order is a pure function of ``(seed, epoch)``, as in the parent class; ``set_position``
    skips the first ``start`` indices of this rank's share, so a run resumed after ``k`` batches
    sees exactly the batches ``k, k+1, ...`` that the interrupted run would have seen.
    """

    def __init__(self, dataset, *, num_replicas: int, rank: int, shuffle: bool, seed: int,
                 drop_last: bool = True) -> None:
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed,
                         drop_last=drop_last)
        self.start = 0

    def set_position(self, epoch: int, start: int) -> None:
        """Use the order of ``epoch`` and skip its first ``start`` samples (of this rank)."""
        self.set_epoch(epoch)
        self.start = start

    def __iter__(self) -> Iterator[int]:
        return iter(list(super().__iter__())[self.start:])

    def __len__(self) -> int:
        return max(0, self.num_samples - self.start)
