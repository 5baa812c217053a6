"""The page faults of repeated forward and backward rounds with and without glibc keeping freed memory
(`python -m ftlkit.investigations.bench --page-faults`; ftlkit.cpu.keep_freed_memory, the `malloc_keep` key)."""

from __future__ import annotations

import json
import subprocess
import sys

# Six forward and backward rounds of a small conv net whose activations are tens of MB each,
# printing the minor page faults of each round (argv[1]: keep, glibc keeping freed memory, or default).
PAGE_FAULT_PROBE = """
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


def page_faults() -> dict[str, list[int]]:
    """The minor page faults of each of the probe's rounds, by glibc's mode: default and keep."""
    result = {}
    for mode in ("default", "keep"):
        out = subprocess.run(
            [sys.executable, "-c", PAGE_FAULT_PROBE, mode], capture_output=True, text=True, check=True
        ).stdout
        result[mode] = json.loads(out.strip().splitlines()[-1])["faults"]
    return result
