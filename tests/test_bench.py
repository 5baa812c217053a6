"""The benchmark at smoke sizes: every figure the issue names, consistent with each other."""

import json

import pytest

from ftlkit import bench

KEYS = ("decisions_per_s_serial", "decisions_per_s_parallel", "update_s", "precision", "flops_per_update",
        "achieved_flops", "peak_flops_fp32", "peak_flops_bf16", "utilization", "peak_memory_mb",
        "hours_per_1e6_steps", "device")


def test_bench_writes_consistent_figures(tmp_path, capsys):
    out = tmp_path / "bench.json"
    bench.main(["--profile", "smoke", "--decisions", "20", "--repeats", "2", "--json", str(out)])
    result = json.loads(out.read_text())
    assert set(KEYS) <= set(result)
    assert isinstance(result["precision"], str) and isinstance(result["device"], str)
    assert result["flops_per_update"] > 0 and result["update_s"] > 0
    assert result["achieved_flops"] == pytest.approx(result["flops_per_update"] / result["update_s"])
    peak = result["peak_flops_bf16"] if result["precision"] in ("bfloat16", "float16") else result["peak_flops_fp32"]
    assert result["utilization"] == pytest.approx(result["achieved_flops"] / peak)
    assert result["hours_per_1e6_steps"] > 0
    assert "hours per 1e6 environment steps" in capsys.readouterr().out
