"""One training update named part by part and operator by operator: `python -m ftlkit.investigations.bench --ops`.

Every aten operator of one eager update is timed (on CUDA with a synchronisation on each side)
and its FLOPs counted (torch.utils.flop_counter's formulas). Each operator is charged to a part
of the update: forward operators to the part whose code dispatched them (the encoder, the observe
loop, ...), backward operators to the part whose forward operator made the autograd node that
runs them. With `onednn`, it also lists the oneDNN implementation of every convolution and matmul
(forward and backward), from oneDNN's verbose log, so a kernel that misses AMX or AVX-512 shows.
"""

from __future__ import annotations

import bisect
import os
import re
import sys
import tempfile
import time
from collections import Counter, defaultdict
from collections.abc import Callable
from typing import Any

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils._pytree import tree_leaves
from torch.utils.flop_counter import flop_registry

from ftlkit import cpu
from ftlkit.model import dreamer, fast, losses

# The update's parts along the pipeline; the GRU cell's share of both RSSM loops is its own
# part; "other" is what no part's code dispatched.
PARTS = (
    "encoder",
    "observe (RSSM)",
    "decoder",
    "heads (reward, value)",
    "imagination (RSSM)",
    "actor",
    "GRU cell (float32)",
    "losses",
    "gradients (unscale, clip)",
    "optimiser",
    "other",
)


class PartProfile(TorchDispatchMode):
    """Seconds, FLOPs and calls of every operator dispatched while active, keyed by (part,
    direction, operator); `part` is the innermost tracked call (`track`) running."""

    def __init__(self, device: torch.device):
        super().__init__()
        self.cuda = device.type == "cuda"
        self.stack = ["other"]
        self.seqs: list[int] = []  # autograd sequence numbers of forward outputs, ascending
        self.seq_parts: list[str] = []
        self.seconds: dict[tuple[str, str, str], float] = defaultdict(float)
        self.flops: dict[tuple[str, str, str], float] = defaultdict(float)
        self.calls: Counter = Counter()

    def track(self, owner, name: str, part: str) -> None:
        """Charge what owner.name(...) dispatches to `part` (an instance, module or class attribute,
        a static method included)."""
        real = getattr(owner, name)
        static = isinstance(owner, type) and isinstance(vars(owner).get(name), staticmethod)

        def tracked(*args, **kwargs):
            self.stack.append(part)
            try:
                return real(*args, **kwargs)
            finally:
                self.stack.pop()

        self._restore.append((owner, name, vars(owner)[name] if static else real))
        setattr(owner, name, staticmethod(tracked) if static else tracked)

    def node_part(self, sequence_nr: int) -> str:
        """The part of the forward operator that made the autograd node `sequence_nr`: the first
        recorded output at or after it (a composite operator's inner nodes come just before)."""
        i = bisect.bisect_left(self.seqs, sequence_nr)
        return self.seq_parts[i] if i < len(self.seqs) else "other"

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        node = torch._C._current_autograd_node()
        key = (
            self.node_part(node._sequence_nr()) if node is not None else self.stack[-1],
            "backward" if node is not None else "forward",
            func._schema.name,
        )
        if self.cuda:
            torch.cuda.synchronize()
        start = time.perf_counter()
        out = func(*args, **kwargs)
        if self.cuda:
            torch.cuda.synchronize()
        self.seconds[key] += time.perf_counter() - start
        self.calls[key] += 1
        count = flop_registry.get(func._overloadpacket)
        if count is not None:
            self.flops[key] += count(*args, **kwargs, out_val=out)
        return out

    def __enter__(self):
        self._restore: list[tuple[object, str, Callable]] = []
        self._outputs = _OutputParts(self)
        self._outputs.__enter__()
        return super().__enter__()

    def __exit__(self, *exc):
        super().__exit__(*exc)
        self._outputs.__exit__(*exc)
        for owner, name, real in reversed(self._restore):
            setattr(owner, name, real)


class _OutputParts(TorchFunctionMode):
    """Records the part active when each forward output's autograd node was made."""

    def __init__(self, profile: PartProfile):
        super().__init__()
        self.profile = profile

    def __torch_function__(self, func, types, args=(), kwargs=None):
        out = func(*args, **(kwargs or {}))
        for leaf in tree_leaves(out):
            if isinstance(leaf, torch.Tensor) and leaf.grad_fn is not None:
                seq = leaf.grad_fn._sequence_nr()
                if not self.profile.seqs or seq > self.profile.seqs[-1]:
                    self.profile.seqs.append(seq)
                    self.profile.seq_parts.append(self.profile.stack[-1])
        return out


def profile_update(agent, batch) -> PartProfile:
    """One eager update of agent on batch, its operators charged to PARTS."""
    profile = PartProfile(agent.device)
    with profile:
        for module, part in [
            (agent.encoder, "encoder"),
            (agent.decoder, "decoder"),
            (agent.reward, PARTS[3]),
            (agent.value, PARTS[3]),
            (agent.actor, "actor"),
        ]:
            profile.track(module, "forward", part)
        profile.track(agent.rssm, "observe", "observe (RSSM)")
        profile.track(agent.rssm, "imagine", "imagination (RSSM)")
        for step in ("gru_hidden_gates", "gru_step"):  # in both loops
            profile.track(fast, step, "GRU cell (float32)")
        for name in [
            n
            for n in vars(losses)
            if not n.startswith("_")
            and callable(getattr(losses, n))
            and getattr(getattr(losses, n), "__module__", "") == losses.__name__
        ]:
            profile.track(losses, name, "losses")
        profile.track(dreamer, "preprocess", "encoder")  # the decoder's target too
        profile.track(dreamer, "kl", "losses")
        profile.track(agent, "_gradients", "gradients (unscale, clip)")
        for opt in (agent.model_opt, agent.actor_opt, agent.value_opt):
            profile.track(opt, "step", "optimiser")
        agent.update(batch)
    return profile


def part_table(profile: PartProfile) -> list[dict]:
    """One row per part: forward and backward milliseconds, GFLOP and GFLOP/s."""
    rows = []
    for part in PARTS:
        row: dict[str, Any] = {"part": part}
        for direction in ("forward", "backward"):
            keys = [k for k in profile.seconds if k[0] == part and k[1] == direction]
            row[f"{direction}_ms"] = 1000 * sum(profile.seconds[k] for k in keys)
            row[f"{direction}_gflop"] = sum(profile.flops[k] for k in keys) / 1e9
        seconds = (row["forward_ms"] + row["backward_ms"]) / 1000
        row["gflop_per_s"] = (row["forward_gflop"] + row["backward_gflop"]) / seconds if seconds else 0.0
        rows.append(row)
    return rows


def operator_table(profile: PartProfile, top: int = 20) -> list[dict]:
    """The `top` operators by time, each (part, direction, operator) a row."""
    keys = sorted(profile.seconds, key=lambda k: profile.seconds[k], reverse=True)[:top]
    return [
        {
            "part": p,
            "direction": d,
            "operator": op,
            "calls": profile.calls[(p, d, op)],
            "ms": 1000 * profile.seconds[(p, d, op)],
            "gflop_per_s": profile.flops[(p, d, op)] / profile.seconds[(p, d, op)] / 1e9,
        }
        for p, d, op in keys
    ]


ONEDNN_LINE = re.compile(r"onednn_verbose,(?:[^,]*,)*?exec,cpu,([a-z_]+),([^,]+),([a-z_]+),([^,]*),")


def onednn_kernels(agent, batch) -> Counter:
    """(primitive, direction, implementation) -> executions in one update, from oneDNN's verbose
    log (stdout, captured at the file descriptor). Empty where torch runs no oneDNN primitive."""
    sys.stdout.flush()
    with tempfile.TemporaryFile("w+") as log:
        saved = os.dup(1)
        os.dup2(log.fileno(), 1)
        try:
            with torch.backends.mkldnn.verbose(torch.backends.mkldnn.VERBOSE_ON):
                agent.update(batch)
        finally:
            sys.stdout.flush()
            os.dup2(saved, 1)
            os.close(saved)
        log.seek(0)
        lines = log.read().splitlines()
    kernels: Counter = Counter()
    for line in lines:
        match = ONEDNN_LINE.match(line)
        if match:
            primitive, implementation, direction, _ = match.groups()
            kernels[
                (primitive, direction.removeprefix("forward_").replace("backward_", "backward "), implementation)
            ] += 1
    return kernels


def report(result: dict) -> str:
    """bench.ops_run's result as text: the machine, the parts, the top operators, oneDNN's fast."""
    parts, total_ms = result["parts"], sum(r["forward_ms"] + r["backward_ms"] for r in result["parts"])
    on_cpu = f" ({cpu.cpu_label(result)})" if result["device"] == "cpu" else ""
    lines = [
        f"device {result['device']}{on_cpu}, precision {result['precision']}, threads {result['threads']}, "
        f"profile {result['profile']}, torch {result['torch']}",
        f"one update, its operators timed one by one: {total_ms:.0f} ms in operators; the same update "
        f"uninstrumented {1000 * result['update_s']:.0f} ms",
        f"  {'part':26s} {'forward ms':>10s} {'backward ms':>11s} {'share':>6s} {'GFLOP':>7s} {'GFLOP/s':>8s}",
    ]
    for r in parts:
        ms = r["forward_ms"] + r["backward_ms"]
        lines.append(
            f"  {r['part']:26s} {r['forward_ms']:10.1f} {r['backward_ms']:11.1f} {100 * ms / total_ms:5.1f}% "
            f"{r['forward_gflop'] + r['backward_gflop']:7.2f} {r['gflop_per_s']:8.1f}"
        )
    lines.append(
        f"  top operators:\n  {'operator':32s} {'part':26s} {'direction':9s} {'calls':>5s} {'ms':>7s} {'GFLOP/s':>8s}"
    )
    for r in result["operators"]:
        lines.append(
            f"  {r['operator']:32s} {r['part']:26s} {r['direction']:9s} {r['calls']:5d} {r['ms']:7.1f} "
            f"{r['gflop_per_s']:8.1f}"
        )
    if result["onednn"] is not None:
        lines.append("  oneDNN primitives (executions): " + ("none ran" if not result["onednn"] else ""))
        for primitive, direction, implementation, n in result["onednn"]:
            lines.append(f"    {primitive:14s} {direction:18s} {implementation:36s} {n:4d}")
    return "\n".join(lines)
