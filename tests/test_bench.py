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


def test_real_run_times_whole_training_rounds(tmp_path, capsys):
    out = tmp_path / "bench.json"
    bench.main(["--profile", "smoke", "--decisions", "20", "--repeats", "2", "--real-run", "300",
                "--json", str(out)])
    result = json.loads(out.read_text())
    assert result["real_run_task"] == bench.REAL_RUN_TASK
    assert result["real_run_steps"] == 200  # rows at 100, 200 and 300 steps: two whole rounds between them
    assert result["real_run_hours_per_1e6_steps"] > 0 and result["real_run_projected_hours"] > 0
    assert "real run (halfcheetah, 200 steps after prefill)" in capsys.readouterr().out


def test_real_run_shorter_than_two_rounds_is_refused_before_any_compute(capsys):
    with pytest.raises(SystemExit) as exit_info:
        bench.main(["--profile", "smoke", "--real-run", "150"])
    assert exit_info.value.code == 2
    captured = capsys.readouterr()
    assert "real-run: at least 2 x train_every = 200" in captured.err and "decisions/s" not in captured.out
