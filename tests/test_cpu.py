"""The process-wide CPU settings (ftlkit.cpu): glibc keeping freed memory, threads, the instruction-set limits."""

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

# A 64 MiB block, above glibc's largest mmap threshold (32 MiB on 64-bit): glibc serves it with
# mmap and unmaps it on free unless keep_freed_memory has run. mallinfo2 counts the bytes in
# mmapped blocks (hblkhd) and the free bytes kept in the heap (fordblks): a property of the
# allocator, the same on every CPU and under any load (the page faults it saves are measured by
# `python -m ftlkit.investigations.bench --page-faults`).
PROBE = """
import ctypes, json, sys
from ftlkit import cpu
class Info(ctypes.Structure):
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = Info
libc.malloc.restype, libc.malloc.argtypes = ctypes.c_void_p, [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
kept = cpu.keep_freed_memory() if sys.argv[1] == "keep" else False
size = 64 * 2**20
before = libc.mallinfo2()
block = libc.malloc(size)
during = libc.mallinfo2()
libc.free(block)
after = libc.mallinfo2()
print(json.dumps({"kept": kept, "mmapped": during.hblkhd - before.hblkhd,
                  "kept_free": after.fordblks - before.fordblks}))
"""


def probe(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_keep_freed_memory_serves_large_blocks_from_the_heap_and_keeps_them():
    size = 64 * 2**20
    default, kept = probe("default"), probe("keep")
    assert default["kept"] is False and kept["kept"] is True
    assert default["mmapped"] >= size and default["kept_free"] < size  # mmapped, unmapped on free
    assert kept["mmapped"] == 0 and kept["kept_free"] >= size  # from the heap, kept for reuse


def test_configure_sets_threads_and_reports_the_allocator():
    import torch

    from ftlkit import cpu

    threads = torch.get_num_threads()
    try:
        assert cpu.configure(1, keep_memory=False) == {"threads": 1, "malloc_keep": False}
    finally:
        torch.set_num_threads(threads)


def test_bf16_is_not_fast_where_onednn_is_capped_below_it(monkeypatch):
    from ftlkit import cpu

    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert cpu.has_fast_bf16() is False
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "avx512_core")
    assert cpu.has_fast_bf16() is False


def test_isa_limit_names_the_limits_set_in_full(monkeypatch):
    from ftlkit import cpu

    for key in cpu.ISA_LIMITS["avx2"]:
        monkeypatch.delenv(key, raising=False)
    assert cpu.isa_limit() is None
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    assert cpu.isa_limit() is None  # one library limited, the others not: not the emulated machine
    for key, value in cpu.ISA_LIMITS["avx2"].items():
        monkeypatch.setenv(key, value)
    assert cpu.isa_limit() == "avx2"


@pytest.mark.slow
def test_numerics_hold_on_an_avx2_cpu(tmp_path):
    """tests/test_numerics.py once more with torch's kernels, oneDNN and MKL limited to AVX2 (the
    limits of `bench --isa avx2`): on any machine, the checks of a CPU without AMX or AVX-512
    such as AMD's Zen 2, whose bf16 is emulated."""
    import torch

    from ftlkit import cpu

    if torch.backends.cpu.get_cpu_capability() == "AVX2" and cpu.isa_limit() is None:
        pytest.skip(
            "this CPU's own kernels are AVX2 (an AMD Zen 2, say): the suite's own run of "
            "tests/test_numerics.py is the AVX2 run"
        )
    env = {**os.environ, **cpu.ISA_LIMITS["avx2"]}
    kernels = subprocess.run(
        [sys.executable, "-c", "import torch; print(torch.backends.cpu.get_cpu_capability())"],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert kernels == "AVX2"
    numerics = Path(__file__).with_name("test_numerics.py")
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-q",
            "-p",
            "no:cacheprovider",
            "--basetemp",
            str(tmp_path / "numerics"),
            str(numerics),
        ],
        env=env,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stdout[-4000:]
