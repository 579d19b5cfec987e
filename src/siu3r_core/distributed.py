"""Process-group helpers shared by ``train``, ``eval`` and ``infer --batch`` under torchrun: the torchrun
environment, each rank's device (``cuda:LOCAL_RANK``, or its share of the CPU threads), rank-0-only side effects,
all-reduce of scalars, gathering Python objects, sharding a job list by rank."""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist


@dataclass
class DistInfo:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1


def env_info() -> DistInfo:
    """Rank, world size and local rank from the torchrun environment (a single process: 0, 1, 0)."""
    return DistInfo(
        int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1")), int(os.environ.get("LOCAL_RANK", "0"))
    )


def init_distributed(device: str) -> DistInfo:
    """Join the process group torchrun set up (NCCL on CUDA, gloo on CPU); a no-op for a single process."""
    info = env_info()
    if not info.enabled:
        return DistInfo()
    if not dist.is_initialized():
        backend = "nccl" if device.startswith("cuda") else "gloo"
        if backend == "nccl":
            torch.cuda.set_device(info.local_rank)
        dist.init_process_group(backend=backend)
    return info


def all_reduce_mean(x: torch.Tensor, info: DistInfo) -> torch.Tensor:
    if not info.enabled:
        return x
    y = x.detach().clone()
    dist.all_reduce(y)
    return y / info.world_size


def all_reduce_any(flag: bool, info: DistInfo, device: str = "cpu") -> bool:
    """True on every rank if ``flag`` is true on any rank (NCCL needs the tensor on the rank's GPU)."""
    if not info.enabled:
        return flag
    t = torch.tensor([1.0 if flag else 0.0], device=device if device.startswith("cuda") else "cpu")
    dist.all_reduce(t, op=dist.ReduceOp.MAX)
    return bool(t.item() > 0)


def barrier(info: DistInfo) -> None:
    if info.enabled:
        dist.barrier()


def shutdown(info: DistInfo) -> None:
    if info.enabled and dist.is_initialized():
        dist.destroy_process_group()


def rank_device(device: str, info: DistInfo) -> str:
    """The device this rank computes on: a bare ``cuda`` becomes ``cuda:LOCAL_RANK`` (one GPU per rank); on the
    CPU, ranks of one node share its cores (``SIU3R_THREADS`` threads each when set, else cores // ranks)."""
    if not info.enabled:
        return device
    if device == "cuda":
        return f"cuda:{info.local_rank}"
    if device == "cpu":
        local_world = int(os.environ.get("LOCAL_WORLD_SIZE", "1"))
        threads = os.environ.get("SIU3R_THREADS")
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        torch.set_num_threads(max(1, int(threads) if threads else cores // max(1, local_world)))
    return device


def shard(items: list, info: DistInfo) -> list[int]:
    """Indices of ``items`` this rank handles: every world_size-th one, starting at its rank."""
    return list(range(info.rank, len(items), info.world_size))


def all_gather_objects(obj, info: DistInfo) -> list:
    """Every rank's ``obj`` (picklable, our own data only), in rank order, on every rank."""
    if not info.enabled:
        return [obj]
    out = [None] * info.world_size
    dist.all_gather_object(out, obj)
    return out
