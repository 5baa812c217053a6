"""Process-wide settings of a training or benchmark process: torch's CPU threads, glibc's malloc
and, on a GPU, cuDNN's autotuner and TF32 matmuls; what the CPU's instruction set makes fast;
the CPU as the benchmark's reports name it."""

from __future__ import annotations

import ctypes
import os
import platform
import subprocess

import torch

M_TRIM_THRESHOLD, M_MMAP_MAX = -1, -4  # mallopt parameters (<malloc.h>)
# Instruction-set limits under which a newer x86 CPU runs torch's own kernels, oneDNN and MKL as
# an older one does (`bench --isa`): each library reads its variable when it loads.
ISA_LIMITS = {
    "avx2": {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2", "MKL_ENABLE_INSTRUCTIONS": "AVX2"},
    "avx512": {
        "ATEN_CPU_CAPABILITY": "avx512",
        "ONEDNN_MAX_CPU_ISA": "AVX512_CORE",
        "MKL_ENABLE_INSTRUCTIONS": "AVX512",
    },
}
# oneDNN's instruction sets below AVX512_CORE_BF16: capped at one of these, it has no bf16 matmul.
ONEDNN_WITHOUT_BF16 = {"SSE41", "AVX", "AVX2", "AVX2_VNNI", "AVX2_VNNI_2", "AVX512_CORE", "AVX512_CORE_VNNI"}
# A GPU run's own CPU work (sampling and copying batches, one environment) needs few threads:
# all cores per run would oversubscribe the CPU beside environment workers and parallel runs.
GPU_RUN_THREADS = 2
CPU = torch.device("cpu")


def configure(threads: int, keep_memory: bool, device: torch.device = CPU) -> dict[str, object]:
    """Set torch's CPU threads (0: one per core, or GPU_RUN_THREADS for a CUDA device), with
    keep_memory glibc's reuse of freed memory, and for a CUDA device cuDNN's autotuner (fixed
    shapes: each convolution's fastest algorithm is found once) and TF32 float32 matmuls."""
    default = GPU_RUN_THREADS if device.type == "cuda" else os.cpu_count() or 1
    torch.set_num_threads(threads or default)
    if device.type == "cuda":
        torch.backends.cudnn.benchmark = True
        torch.set_float32_matmul_precision("high")
    kept = keep_freed_memory() if keep_memory else False
    return {"threads": torch.get_num_threads(), "malloc_keep": kept}


def cpu_flags() -> str:
    """/proc/cpuinfo, whose flags name the CPU's instruction sets ('' where there is none)."""
    try:
        return open("/proc/cpuinfo").read()
    except OSError:
        return ""


def has_fast_bf16() -> bool:
    """True where the CPU has AMX or AVX-512-BF16 and oneDNN is not capped below them, so bf16
    matmuls are fast (elsewhere oneDNN emulates them at a few GFLOP/s)."""
    flags = cpu_flags()
    capped = os.environ.get("ONEDNN_MAX_CPU_ISA", "ALL").upper() in ONEDNN_WITHOUT_BF16
    return (" amx_bf16" in flags or " avx512_bf16" in flags) and not capped


def has_avx512() -> bool:
    """True where the CPU has AVX-512, whose float32 kernels differ from AVX2's in the last bits."""
    return " avx512f" in cpu_flags()


def isa_limit() -> str | None:
    """The ISA_LIMITS entry this process runs under, None where it runs on the CPU as it is."""
    return next((name for name, env in ISA_LIMITS.items() if all(os.environ.get(k) == v for k, v in env.items())), None)


def run_limited(isa: str, command: list[str]) -> int:
    """command (a Python process) run anew under ISA_LIMITS[isa], since each library reads its limit as it
    loads (`bench --isa`, `reproduce --isa`); its exit status."""
    return subprocess.run(command, env={**os.environ, **ISA_LIMITS[isa]}).returncode


def keep_freed_memory() -> bool:
    """Make glibc's malloc keep freed memory for reuse: no mmap for large blocks, no trimming.

    An update allocates and frees activations of up to hundreds of MB. glibc serves each block
    above its mmap threshold (at most 32 MiB) with fresh pages and unmaps it on free, so a
    paper-sized update takes about 1.7 million page faults, 15% of its CPU time. Kept memory
    raises peak resident memory by about a third. Returns False where the C library is not
    glibc (nothing is changed there).
    """
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    libc = ctypes.CDLL("libc.so.6")
    return bool(libc.mallopt(M_MMAP_MAX, 0)) and bool(libc.mallopt(M_TRIM_THRESHOLD, 2**31 - 1))


def cpu_label(result: dict) -> str:
    """The CPU of a result, as the reports print it."""
    limit = f", limited to {result['isa_limit']} (--isa)" if result["isa_limit"] else ""
    return f"{result['cpu']}, {result['cpu_kernels']} kernels{limit}"
