"""torch.distributed set-up from torchrun's environment; DDP and FSDP2 wrapping."""

from __future__ import annotations

import contextlib
import datetime
import os
from dataclasses import dataclass

import torch
import torch.distributed as tdist
from torch import nn


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    local_rank: int = 0
    world_size: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def init_distributed(device: str = "auto") -> DistInfo:
    """Read RANK/WORLD_SIZE/LOCAL_RANK (torchrun) and start a process group when world > 1.

    NCCL on CUDA, gloo on the CPU. Without torchrun's variables this is a single process.
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() if device == "auto" else device.startswith("cuda")
    dev = torch.device(f"cuda:{local}") if use_cuda else torch.device("cpu")
    if use_cuda:
        torch.cuda.set_device(dev)
    if world > 1 and not tdist.is_initialized():
        tdist.init_process_group(
            backend="nccl" if use_cuda else "gloo",
            rank=rank,
            world_size=world,
            timeout=datetime.timedelta(minutes=30),
            device_id=dev if use_cuda else None,
        )
    return DistInfo(rank=rank, local_rank=local, world_size=world, device=dev)


def barrier(info: DistInfo) -> None:
    if info.distributed:
        tdist.barrier()


def all_reduce_mean(values: dict[str, float], info: DistInfo) -> dict[str, float]:
    if not info.distributed or not values:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=_comm_device(info))
    tdist.all_reduce(t)
    t /= info.world_size
    return dict(zip(keys, t.tolist()))


def _comm_device(info: DistInfo) -> torch.device:
    return info.device if info.device.type == "cuda" else torch.device("cpu")


def shutdown(info: DistInfo) -> None:
    if info.distributed and tdist.is_initialized():
        tdist.destroy_process_group()


def _layer_modules(model: nn.Module) -> list[nn.Module]:
    """The units to shard one by one: FSDP2 gathers a unit's parameters in its forward pre-hook,
    so a unit must be a module that is CALLED. SigLIP encoder layers are; Human0 runs the Gemma
    decoder layers of its two experts by hand (shared attention), calling their norms, q/k/v/o
    projections and MLPs, so those are the units there."""
    units: list[nn.Module] = []
    for m in model.modules():
        name = type(m).__name__
        if name.endswith("EncoderLayer"):
            units.append(m)
        elif name.endswith("DecoderLayer"):
            attn = getattr(m, "self_attn", None)
            for child in ("input_layernorm", "post_attention_layernorm", "mlp"):
                if hasattr(m, child):
                    units.append(getattr(m, child))
            if attn is not None:
                units += [
                    getattr(attn, p) for p in ("q_proj", "k_proj", "v_proj", "o_proj") if hasattr(attn, p)
                ]
    return units


def wrap_model(model: nn.Module, info: DistInfo, parallel: str, bf16: bool) -> nn.Module:
    """DDP (replicated) or FSDP2 (``fully_shard`` per transformer layer, then the root)."""
    if not info.distributed and parallel != "fsdp":
        return model
    if parallel == "fsdp":
        from torch.distributed.fsdp import MixedPrecisionPolicy, fully_shard

        mp = MixedPrecisionPolicy(param_dtype=torch.bfloat16, reduce_dtype=torch.float32) if bf16 else None
        kw = {"mp_policy": mp} if mp is not None else {}
        for layer in _layer_modules(model):
            fully_shard(layer, **kw)
        fully_shard(model, **kw)
        return model
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [info.device.index] if info.device.type == "cuda" else None
    # the discriminator is skipped when it is disabled, and frozen parts have no grads
    return DDP(model, device_ids=ids, find_unused_parameters=True)


def unwrap(model: nn.Module) -> nn.Module:
    return (
        model.module
        if hasattr(model, "module") and isinstance(model, nn.parallel.DistributedDataParallel)
        else model
    )


def no_sync(model: nn.Module, parallel: str, active: bool):
    """Skip the gradient all-reduce on accumulation micro-steps before the last."""
    if not active:
        return contextlib.nullcontext()
    if isinstance(model, nn.parallel.DistributedDataParallel):
        return model.no_sync()
    if parallel == "fsdp" and hasattr(model, "set_requires_gradient_sync"):

        @contextlib.contextmanager
        def _ctx():
            model.set_requires_gradient_sync(False)
            try:
                yield
            finally:
                model.set_requires_gradient_sync(True)

        return _ctx()
    return contextlib.nullcontext()
