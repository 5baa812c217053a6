"""What a piece of eager code dispatches (the benchmark's and the GPU-readiness tests' counts): the aten
operators that launch a kernel on a GPU, and the host synchronisations among them (docs/gpu.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import torch
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import FlopCounterMode

from ftlkit.config import Config
from ftlkit.training.factory import build_agent

# Operators that make the host wait for the device: a value read back, or an output shape
# that depends on the data (boolean masks and the like).
SYNC_OPS = {
    "aten::_local_scalar_dense",
    "aten::nonzero",
    "aten::masked_select",
    "aten::is_nonzero",
    "aten::equal",
    "aten::allclose",
    "aten::unique_consecutive",
    "aten::_unique2",
    "aten::unique_dim",
    "aten::repeat_interleave",
}
# Allocations without a kernel.
NO_KERNEL_OPS = {"aten::empty", "aten::empty_strided", "aten::empty_like"}
# Readbacks that never reach the dispatcher.
READBACKS = ("tolist", "numpy", "__array__")


class DispatchCounter(TorchDispatchMode):
    """Counts the aten operators one piece of eager code dispatches: `kernels` (views and bare
    allocations aside, each launches a kernel on a GPU) and `syncs` (the names of those that
    make the host wait for the device, readbacks included). Tensor values are unchanged."""

    def __init__(self):
        super().__init__()
        self.kernels, self.syncs = 0, []
        self._patched: dict[str, object] = {}

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        name = func._schema.name
        if name in SYNC_OPS or _is_mask_index(name, args) or _reads_back(func, args, kwargs or {}):
            self.syncs.append(name)
        if not func.is_view and name not in NO_KERNEL_OPS:
            self.kernels += 1
        return func(*args, **(kwargs or {}))

    def __enter__(self):
        for method in READBACKS:
            real = self._patched[method] = getattr(torch.Tensor, method)
            setattr(torch.Tensor, method, self._counting(method, real))
        return super().__enter__()

    def __exit__(self, *exc):
        for method, real in self._patched.items():
            setattr(torch.Tensor, method, real)
        return super().__exit__(*exc)

    def _counting(self, method: str, real):
        def wrapper(tensor, *args, **kwargs):
            self.syncs.append(f"Tensor.{method}")
            return real(tensor, *args, **kwargs)

        return wrapper


def _is_mask_index(name: str, args: tuple) -> bool:
    """x[mask] and x[mask] = v with a boolean mask: the result's size is the mask's count."""
    if name not in ("aten::index", "aten::index_put", "aten::index_put_") or len(args) < 2:
        return False
    return any(isinstance(i, torch.Tensor) and i.dtype in (torch.bool, torch.uint8) for i in args[1])


def _reads_back(func, args: tuple, kwargs: dict) -> bool:
    """A copy from an accelerator to the host."""
    if func._schema.name not in ("aten::_to_copy", "aten::copy_"):
        return False
    src = args[1] if func._schema.name == "aten::copy_" else args[0]
    dst = args[0].device if func._schema.name == "aten::copy_" else kwargs.get("device") or src.device
    return src.device.type != "cpu" and torch.device(dst).type == "cpu"


def dispatch_counts(cfg: Config, batch) -> dict[str, int | float]:
    """The FLOPs of one eager update (torch's FLOP counter), the operators it and one policy step
    (all the run's environments) dispatch, and its host synchronisations (DispatchCounter), after
    one update of warm-up. Eager also where cfg compiles: a compiled update takes no dispatch mode."""
    agent = build_agent(dataclasses.replace(cfg, compile=False))
    agent.update(batch)
    flops = FlopCounterMode(display=False)
    with flops:
        agent.update(batch)
    with DispatchCounter() as update:
        agent.update(batch)
    n_envs = len(cfg.tasks) * cfg.envs_per_task
    policy = agent.policy(explore=True, seed=0)
    policy.reset(n_envs)
    obs, active = zero_obs(agent, n_envs), np.ones(n_envs, bool)
    policy.act(obs, active)
    with DispatchCounter() as decision:
        policy.act(obs, active)
    return {
        "flops_per_update": float(flops.get_total_flops()),
        "kernels_per_update": update.kernels,
        "host_syncs_per_update": len(update.syncs),
        "kernels_per_decision": decision.kernels,
    }


def zero_obs(agent, n_envs: int) -> np.ndarray:
    return np.zeros((n_envs, *agent.obs_shape), np.uint8 if agent.cfg.obs == "pixels" else np.float32)
