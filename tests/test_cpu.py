"""glibc keeps freed memory for reuse once ftlkit.cpu.keep_freed_memory has run."""
import json
import platform
import subprocess
import sys

import pytest

# Six forward/backward rounds of a small conv net whose activations are tens of MB each.
PROBE = """
import json, resource, sys, torch
from ftlkit import cpu
kept = cpu.keep_freed_memory() if sys.argv[1] == "keep" else False
torch.manual_seed(0)
torch.set_num_threads(1)
net = torch.nn.Sequential(torch.nn.Conv2d(3, 16, 3), torch.nn.ReLU(), torch.nn.Conv2d(16, 3, 3))
x = torch.randn(128, 3, 64, 64)
faults = []
for _ in range(6):
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    net(x).square().mean().backward()
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
print(json.dumps({"kept": kept, "faults": faults}))
"""


def probe(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
@pytest.mark.slow
def test_repeated_rounds_reuse_freed_memory_without_page_faults():
    default, kept = probe("default"), probe("keep")
    assert kept["kept"] is True and default["kept"] is False
    assert max(kept["faults"][-2:]) < 100           # steady state: every block is one freed before
    assert min(default["faults"][-2:]) > 1000       # without it, each round's big blocks fault again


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
