"""Fast inference for a Human0: the whole 10-step sampling as one compiled graph, replayed as a CUDA graph.

    sampler = Sampler(model, compile=True, cuda_graph=True)   # once (the first call compiles/captures)
    actions = sampler(batch, noise)                            # = model.sample_actions(batch, noise)

What it does, each switch on its own:

- The work is ``Human0.sample_actions`` as it is (SigLIP, the prefix KV cache computed once, then
  ``num_steps`` Euler steps of the action expert over the cache), called on fixed shapes: every
  batch of the same shapes (batch size, cameras, image size, prompt length) reuses what was built.
- ``compile``: ``torch.compile`` (``dynamic=False``: one graph per input shape) of two pieces: the
  prefix (SigLIP, language embedding, the KV cache) and one Euler step of the expert over the
  cache, which the loop calls ``num_steps`` times with the time as an input (so compilation costs
  one step, not ten unrolled ones); it fuses the element-wise work between the matmuls and the
  attention. ``compile_backend`` (e.g. ``aot_eager`` in the CPU tests) and ``compile_mode`` are
  ``torch.compile``'s.
- ``cuda_graph`` (CUDA only): the whole call, vision tower and all 10 steps, captured once per
  input shape into a ``torch.cuda.CUDAGraph`` and replayed: no Python, no kernel launches from the
  host, which is what bounds batch-1 latency on a fast GPU. The inputs are copied into the graph's
  static buffers and the output copied out, so callers may reuse or free their tensors.

The results equal ``model.sample_actions`` to float rounding (tests/model/test_fast.py checks the
compiled path on the CPU; the CUDA graph replays exactly the eager kernels). Attention runs through
the model's ``attention`` setting (``sdpa`` by default: fused kernels). Dtype and device are the
model's: ``model.to("cuda", torch.bfloat16)`` first for bf16 on a GPU.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from innon.space import keys as K

from .human0 import Human0, PrefixCache


class Sampler:
    """See the module docstring."""

    def __init__(
        self,
        model: Human0,
        num_steps: int | None = None,
        *,
        compile: bool = False,
        cuda_graph: bool = False,
        compile_mode: str | None = None,
        compile_backend: str | None = None,
    ) -> None:
        if cuda_graph and model.device.type != "cuda":
            raise ValueError(f"cuda_graph needs the model on a CUDA device (it is on {model.device})")
        self.model = model
        self.num_steps = num_steps or model.cfg.num_steps
        self.compile, self.cuda_graph = compile, cuda_graph
        prefix: Callable = self._prefix
        velocity: Callable = self._velocity
        if compile:
            kw = {"dynamic": False, "mode": compile_mode}
            if compile_backend:
                kw["backend"] = compile_backend
            # two graphs: the prefix (SigLIP, language embedding, KV cache) and ONE Euler step, which
            # the loop calls num_steps times (the time is an input): compile time is one step's
            prefix, velocity = torch.compile(prefix, **kw), torch.compile(velocity, **kw)
        self._prefix_fn, self._velocity_fn = prefix, velocity
        self._graphs: dict[tuple, tuple[torch.cuda.CUDAGraph, dict, torch.Tensor]] = {}

    def _prefix(self, inputs: dict[str, torch.Tensor]):
        m = self.model
        prefix, pad, _, _ = m.embed_prefix(inputs)
        latent = m.embed_state(inputs[K.STATE], inputs.get(K.STATE_MASK))
        cache = m.prefix_cache(prefix, pad)
        return latent, tuple(cache.keys), tuple(cache.values), pad

    def _velocity(self, latent, keys, values, pad, x, time):
        cache = PrefixCache(keys=list(keys), values=list(values), pad=pad)
        return self.model.velocity(None, pad, latent, x, time, cache=cache)

    def _sample(self, inputs: dict[str, torch.Tensor], noise: torch.Tensor) -> torch.Tensor:
        # Human0.sample_actions' Euler integration, step for step
        latent, keys, values, pad = self._prefix_fn(inputs)
        bsz = noise.shape[0]
        dt = -1.0 / self.num_steps
        x = noise
        for step in range(self.num_steps):
            time = torch.full((bsz,), 1.0 + step * dt, dtype=torch.float32, device=x.device)
            x = x + dt * self._velocity_fn(latent, keys, values, pad, x, time)
        return x

    def _inputs(self, batch: dict) -> dict[str, torch.Tensor]:
        dev = self.model.device
        return {k: batch[k].to(dev) for k in K.MODEL_INPUTS if k in batch}

    @torch.no_grad()
    def __call__(self, batch: dict, noise: torch.Tensor | None = None) -> torch.Tensor:
        """-> (B, H, action_dim) float32 actions in the normalised space, as ``sample_actions``."""
        inputs = self._inputs(batch)
        bsz = inputs[K.IMAGES].shape[0]
        cfg = self.model.cfg
        if noise is None:
            noise = torch.randn(bsz, cfg.action_horizon, cfg.action_dim, device=self.model.device)
        noise = noise.to(self.model.device, torch.float32)
        if not self.cuda_graph:
            return self._sample(inputs, noise)
        key = tuple((k, tuple(v.shape), v.dtype) for k, v in inputs.items()) + (tuple(noise.shape),)
        if key not in self._graphs:
            self._graphs[key] = self._capture(inputs, noise)
        graph, static, out = self._graphs[key]
        for k, v in inputs.items():
            static[k].copy_(v)
        static["noise"].copy_(noise)
        graph.replay()
        return out.clone()

    def _capture(self, inputs: dict[str, torch.Tensor], noise: torch.Tensor):
        static = {k: v.clone() for k, v in inputs.items()}
        static["noise"] = noise.clone()
        args = {k: v for k, v in static.items() if k != "noise"}
        # warm up on a side stream (compilation, cuBLAS/cuDNN workspaces) before capturing
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):
            for _ in range(3):
                self._sample(args, static["noise"])
        torch.cuda.current_stream().wait_stream(side)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            out = self._sample(args, static["noise"])
        return graph, static, out
