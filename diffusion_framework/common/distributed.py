"""One training run over several processes (torch.distributed): who this process is, and the few
collectives the training loop needs.

`torchrun --nproc_per_node=N train.py ...` sets RANK / WORLD_SIZE / LOCAL_RANK; `Distributed.from_env()`
joins the process group (gloo on the CPU, NCCL on GPUs: the same code path) or, without torchrun, is
the single process it always was. Rank 0 does everything that writes (manifest, checkpoints,
validation, logs); the others train and wait for it at the end of each epoch.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Iterator

import torch
import torch.distributed as dist


@dataclass(frozen=True)
class Distributed:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @classmethod
    def from_env(cls) -> "Distributed":
        """This process's place in a torchrun launch (joining its process group), else a single process."""
        world_size = int(os.environ.get("WORLD_SIZE", "1"))
        if world_size == 1:
            return cls()
        rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
        if not dist.is_initialized():
            backend = "nccl" if torch.cuda.is_available() else "gloo"
            if backend == "nccl":
                torch.cuda.set_device(local_rank)
            dist.init_process_group(backend=backend)
        return cls(rank=rank, world_size=world_size, local_rank=local_rank)

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def barrier(self) -> None:
        if self.enabled:
            dist.barrier()

    def broadcast(self, obj: Any) -> Any:
        """Rank 0's `obj` on every rank (any picklable value)."""
        if not self.enabled:
            return obj
        box = [obj]
        dist.broadcast_object_list(box, src=0)
        return box[0]

    def all_gather(self, obj: Any) -> list[Any]:
        """Every rank's `obj`, in rank order, on every rank."""
        if not self.enabled:
            return [obj]
        out: list[Any] = [None] * self.world_size
        dist.all_gather_object(out, obj)
        return out

    def mean(self, value: torch.Tensor) -> torch.Tensor:
        """The mean of a tensor over the ranks."""
        if not self.enabled:
            return value
        value = value.detach().clone()
        dist.all_reduce(value, op=dist.ReduceOp.SUM)
        return value / self.world_size

    def close(self) -> None:
        if self.enabled and dist.is_initialized():
            dist.destroy_process_group()


class GlobalBatchSampler(torch.utils.data.Sampler[list[int]]):
    """This rank's share of each global batch.

    Every rank draws the same permutation of the dataset from `generator` (seeded identically on
    every rank), cuts it into global batches of `global_batch` indices and takes every
    `world_size`-th index of each, starting at its rank. The ranks together see exactly the batches
    one process sees with `DataLoader(shuffle=True, batch_size=global_batch, generator=generator)`,
    in the same order (one process: the very same batches), so N processes train on the data a
    single one would. A last partial batch too small to give every rank an index is skipped.
    """

    def __init__(self, n: int, global_batch: int, generator: torch.Generator, dist_info: Distributed,
                 drop_last: bool):
        if global_batch % dist_info.world_size:
            raise ValueError(f"dataloader.batch_size={global_batch} (the global batch) must be divisible by the "
                             f"{dist_info.world_size} training processes")
        self.n, self.global_batch, self.generator, self.drop_last = n, global_batch, generator, drop_last
        self.rank, self.world_size = dist_info.rank, dist_info.world_size

    def __iter__(self) -> Iterator[list[int]]:
        order = torch.randperm(self.n, generator=self.generator).tolist()
        for start in range(0, len(order), self.global_batch):
            batch = order[start:start + self.global_batch]
            if len(batch) < self.global_batch and (self.drop_last or len(batch) < self.world_size):
                return
            yield batch[self.rank::self.world_size]

    def __len__(self) -> int:
        full, rest = divmod(self.n, self.global_batch)
        return full + (1 if rest and not self.drop_last and rest >= self.world_size else 0)
