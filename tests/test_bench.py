"""The benchmark at smoke sizes: its figures, its FLOP count against a hand count, its
projected schedule against real runs'."""

import json

import numpy as np
import pandas as pd
import pytest
import torch
from torch.utils.flop_counter import FlopCounterMode

from ftlkit.config import make_config
from ftlkit.investigations import bench, opsprofile
from ftlkit.model import dreamer
from ftlkit.model.networks import ConvEncoder
from ftlkit.training.experiment import train_run
from ftlkit.training.replay import load_episode

KEYS = (
    "decisions_per_s_serial",
    "decisions_per_s_parallel",
    "update_s",
    "precision",
    "flops_per_update",
    "achieved_flops",
    "peak_flops_fp32",
    "peak_flops_bf16",
    "utilization",
    "peak_memory_mb",
    "hours_per_1e6_steps",
    "hours_per_1e6_steps_single_task",
    "device",
    "kernels_per_update",
    "kernels_per_decision",
    "host_syncs_per_update",
)


def test_bench_writes_its_figures(tmp_path, capsys):
    out = tmp_path / "bench.json"
    bench.main(["--profile", "smoke", "--decisions", "20", "--repeats", "2", "--json", str(out)])
    result = json.loads(out.read_text())
    assert set(KEYS) <= set(result)
    assert isinstance(result["precision"], str) and isinstance(result["device"], str)
    assert result["host_syncs_per_update"] == 0
    assert result["kernels_per_update"] > 10 * result["kernels_per_decision"] > 0
    assert "hours per 1e6 environment steps" in capsys.readouterr().out


def test_bench_isa_runs_as_on_an_avx2_cpu(tmp_path, capsys):
    """--isa avx2 reruns the benchmark with torch's kernels, oneDNN and MKL limited to AVX2."""
    out = tmp_path / "bench.json"
    with pytest.raises(SystemExit) as exit_:
        bench.main(["--isa", "avx2", "--profile", "smoke", "--decisions", "20", "--repeats", "1", "--json", str(out)])
    assert exit_.value.code == 0
    result = json.loads(out.read_text())
    assert (result["isa_limit"], result["cpu_kernels"]) == ("avx2", "AVX2")
    assert "limited to avx2" in result["device"]


def test_update_timing_of_a_compiled_update_counts_the_eager_ones_flops(monkeypatch):
    """A compiled update takes no dispatch mode: the FLOPs and operators come from an eager copy."""
    compile_losses = dreamer.Dreamer.compile_losses
    monkeypatch.setattr(dreamer.Dreamer, "compile_losses", lambda self: compile_losses(self, backend="eager"))
    eager, compiled = (
        bench.update_timing(make_config("smoke", {"compile": c}), repeats=1, warmup=1) for c in (False, True)
    )
    assert compiled["flops_per_update"] == eager["flops_per_update"] > 0
    assert compiled["kernels_per_update"] == eager["kernels_per_update"]


def test_flop_count_of_the_encoder_equals_the_hand_count():
    """4 convs, kernel 4, stride 2, depth d-2d-4d-8d on 64x64 images: 2 k^2 C_in C_out H_out W_out each."""
    d, n = 4, 3
    sizes, channels = [31, 14, 6, 2], [3, d, 2 * d, 4 * d, 8 * d]
    hand = sum(2 * 16 * channels[i] * channels[i + 1] * sizes[i] ** 2 for i in range(4)) * n
    counter = FlopCounterMode(display=False)
    with counter:
        ConvEncoder(d)(torch.zeros(n, 64, 64, 3))
    assert counter.get_total_flops() == hand


@pytest.mark.slow
@pytest.mark.parametrize(
    "tasks, envs_per_task", [(["halfcheetah"], 1), (["halfcheetah"], 2), (["hopper", "invertedpendulum"], 1)]
)
def test_projected_schedule_is_the_real_runs(tmp_path, tasks, envs_per_task):
    """The projection's updates, from the episode lengths the run had, are the run's updates."""
    steps = 600
    run = train_run(
        tmp_path / "run",
        "smoke",
        tasks,
        seed=0,
        progress=False,
        overrides={"parallel": False, "threads": 1, "steps": steps, "envs_per_task": envs_per_task},
    )
    episodes = [load_episode(path) for path in run.episodes_dir.iterdir()]
    lengths = {t: np.mean([e.env_steps for e in episodes if e.task == t]) for t in tasks}
    total = sum(e.env_steps for e in episodes)
    cfg = make_config("smoke", {"tasks": tasks, "envs_per_task": envs_per_task})
    real = pd.read_csv(run.train_file)["updates"].iloc[-1]
    assert bench.Schedule(cfg, lengths, total).updates == pytest.approx(
        real, rel=1e-6 if tasks == ["halfcheetah"] else 0.15
    )


def test_real_run_times_whole_training_rounds(tmp_path, capsys):
    out = tmp_path / "bench.json"
    bench.main(["--profile", "smoke", "--decisions", "20", "--repeats", "2", "--real-run", "300", "--json", str(out)])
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


def test_operator_profile_charges_every_operator_to_its_part(tmp_path, capsys):
    """--ops: the parts' FLOPs add up to FlopCounterMode's count of the same update; the
    convolutions' forward and backward land in the encoder and the decoder; oneDNN's kernels are listed."""
    out = tmp_path / "ops.json"
    bench.main(["--profile", "smoke", "--ops", "--json", str(out)])
    assert "top operators" in capsys.readouterr().out
    result = json.loads(out.read_text())
    parts = {r["part"]: r for r in result["parts"]}
    assert list(parts) == list(opsprofile.PARTS)
    for part in ("encoder", "decoder"):  # a convolution's backward: about twice its forward's FLOPs
        assert parts[part]["backward_gflop"] > 1.5 * parts[part]["forward_gflop"] > 0
    assert parts["optimiser"]["forward_ms"] > 0
    assert parts["GRU cell (float32)"]["forward_gflop"] > 0  # its static steps, in both loops
    assert parts["other"]["backward_gflop"] == 0  # no FLOP of the backward is left unassigned
    if torch.backends.mkldnn.is_available():
        assert any(primitive == "convolution" for primitive, *_ in result["onednn"])

    cfg = make_config("smoke", {"tasks": ["hopper", "walker2d"]})
    torch.manual_seed(0)
    agent = bench.build_agent(cfg)
    batch = bench.replay_batches(cfg, agent, str(tmp_path / "replay"), np.random.default_rng(0))()
    counter = FlopCounterMode(display=False)
    with counter:
        agent.update(batch)
    profile = opsprofile.profile_update(agent, batch)
    assert sum(profile.flops.values()) == pytest.approx(counter.get_total_flops(), rel=1e-9)
    assert {part for part, _, op in profile.calls if op.startswith("aten::convolution")} == {"encoder", "decoder"}
    backward = [(part, n) for (part, direction, _), n in profile.calls.items() if direction == "backward"]
    other = sum(n for part, n in backward if part == "other")
    assert other < sum(n for _, n in backward) / 10  # counted, not timed: time shares vary with the machine
