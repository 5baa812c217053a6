"""The benchmark: `python -m ftlkit.investigations.bench [--profile paper|cpu|smoke] [--real-run STEPS] [--ops]
[--isa avx2] [--page-faults] [--json FILE]`.

Measures, in one run on one device: environment throughput (serial and in worker processes),
one full training update at the profile's sizes and precision (seconds, FLOPs counted from the
model's operations, FLOP/s), the peak dense-matmul FLOP/s in float32 and bfloat16, the policy's
cost per decision, peak memory, and the projected hours per 1e6 environment steps at the
profile's schedule; with --real-run, a short real training run that checks the projection.
With --ops, only one update, part by part and operator by operator (ftlkit.investigations.opsprofile). With
--isa, as on an older CPU: an AVX2 machine's figures measured on an AVX-512 one (docs/performance.md).
With --page-faults, only the page faults of repeated forward and backward rounds with and without
glibc keeping freed memory (`malloc_keep`).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch

from ftlkit import cpu
from ftlkit.config import Config, agent_shapes, make_config
from ftlkit.errors import ConfigError, one_line
from ftlkit.investigations.dispatch import dispatch_counts, zero_obs
from ftlkit.investigations.malloc import page_faults
from ftlkit.model.dreamer import resolve_device
from ftlkit.training.collect import throughput
from ftlkit.training.episode import Episode
from ftlkit.training.factory import build_agent, task_specs
from ftlkit.training.prefetch import Prefetcher
from ftlkit.training.provenance import cpu_model
from ftlkit.training.replay import Replay
from ftlkit.training.run_files import TRAIN_FILE
from ftlkit.training.train import prefill_steps, steps_per_round, train, updates_per_round

BENCH_TASKS = ["hopper", "walker2d"]  # a two-task set: two worker processes on two cores
REAL_RUN_TASK = "halfcheetah"  # its episodes always last the time limit: each round is train_every steps
REPLAY_EPISODES = 4  # the timed updates' replay


def env_rates(cfg: Config, decisions: int) -> dict[str, float]:
    """Agent decisions per second with rendering: each task alone serially, and the set in parallel."""
    specs = task_specs(cfg)
    rates = {f"decisions_per_s_{s.task}": throughput([s], decisions, parallel=False) for s in specs}
    rates["decisions_per_s_serial"] = throughput(specs, decisions * len(specs), parallel=False)
    rates["decisions_per_s_parallel"] = throughput(specs, decisions * len(specs), parallel=True)
    return rates


def random_episodes(cfg: Config, count: int) -> list[Episode]:
    """`count` episodes of random data, each as long as the time limit allows."""
    obs_shape, action_size = agent_shapes(cfg)
    rng = np.random.default_rng(0)
    n = cfg.time_limit // cfg.action_repeat + 1
    obs = (
        rng.integers(0, 255, (n, *obs_shape), dtype=np.uint8)
        if cfg.obs == "pixels"
        else rng.standard_normal((n, *obs_shape)).astype(np.float32)
    )
    return [
        Episode(
            cfg.tasks[0],
            obs,
            rng.uniform(-1, 1, (n, action_size)).astype(np.float32),
            rng.standard_normal(n).astype(np.float32),
            cfg.time_limit,
        )
        for _ in range(count)
    ]


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize()


def replay_batches(cfg: Config, agent, folder: str, rng: np.random.Generator):
    """A function that samples one training batch on agent's device from a replay (in folder) of
    REPLAY_EPISODES random episodes."""
    replay = Replay(folder)
    for episode in random_episodes(cfg, REPLAY_EPISODES):
        replay.add(episode)
    return lambda: agent.to_batch(replay.sample(cfg.batch_size, cfg.batch_length, rng, cfg.replay_sampling))


def timed_updates(agent, next_batch, warmup: int, repeats: int) -> list[float]:
    """Seconds of each of `repeats` updates after `warmup` untimed ones, each timed with the wait
    for its batch (next_batch(): a prefetched batch waits only for what prefetching did not hide)."""
    for _ in range(warmup):
        agent.update(next_batch())
    times = []
    for _ in range(repeats):
        _sync(agent.device)
        start = time.perf_counter()
        agent.update(next_batch())
        _sync(agent.device)
        times.append(time.perf_counter() - start)
    return times


def update_timing(cfg: Config, repeats: int = 5, warmup: int = 2) -> dict[str, Any]:
    """Median seconds of one full update (after warm-up), its batch sampled from a replay and
    prefetched as in training, and the FLOPs it performs; the policy step's seconds."""
    torch.manual_seed(0)
    agent = build_agent(cfg)
    with tempfile.TemporaryDirectory() as folder:
        sample = replay_batches(cfg, agent, folder, np.random.default_rng(0))
        batches = iter(Prefetcher(sample, warmup + repeats + 1, agent.device))
        times = timed_updates(agent, lambda: next(batches), warmup, repeats)
        counts = dispatch_counts(cfg, next(batches))
        list(batches)  # joins the prefetch thread
    return {
        "update_s": statistics.median(times),
        "update_s_all": times,
        "policy_s_per_step": policy_timing(agent, len(cfg.tasks) * cfg.envs_per_task),
        **counts,
        "device": str(agent.device),
        "dtype": str(agent.dtype).replace("torch.", ""),
    }


def policy_timing(agent, n_envs: int, steps: int = 50) -> float:
    """Seconds of one batched policy step (encode, filter, act) for n_envs environments."""
    obs = zero_obs(agent, n_envs)
    policy = agent.policy(explore=True, seed=0)
    policy.reset(n_envs)
    active = np.ones(n_envs, bool)
    for _ in range(5):
        policy.act(obs, active)
    start = time.perf_counter()
    for _ in range(steps):
        policy.act(obs, active)
    return (time.perf_counter() - start) / steps


def matmul_peak(dtype: torch.dtype, device: torch.device, n_max: int = 2048, seconds: float = 1.0) -> float:
    """FLOP/s of a large dense matmul: the ceiling the update's FLOP/s is compared with.

    The size doubles from 256 up to n_max while one product takes under a tenth of `seconds`,
    then products repeat for about `seconds`: a precision the hardware only emulates (bf16 on a
    CPU without AMX or AVX-512-BF16) is measured on a smaller matrix and still ends in seconds."""

    def product_s(n: int) -> tuple[torch.Tensor, torch.Tensor, float]:
        a = torch.randn(n, n, device=device, dtype=dtype)
        b = torch.randn(n, n, device=device, dtype=dtype)
        a @ b  # warm-up
        _sync(device)
        start = time.perf_counter()
        a @ b
        _sync(device)
        return a, b, time.perf_counter() - start

    n = 256
    a, b, once = product_s(n)
    while n < n_max and once < seconds / 10:
        n *= 2
        a, b, once = product_s(n)
    repeats, start = 0, time.perf_counter()
    while repeats == 0 or time.perf_counter() - start < seconds:
        a @ b
        _sync(device)
        repeats += 1
    return 2 * n**3 * repeats / (time.perf_counter() - start)


def peak_memory_mb(device: torch.device) -> float:
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def projected_hours(
    cfg: Config,
    update_s: float,
    decisions_per_s: float,
    policy_s: float,
    episode_steps: dict[str, float] | None = None,
    steps: int = 1_000_000,
) -> float:
    """Hours for `steps` environment steps at the run's schedule (Schedule): its updates, and
    its decisions in training and evaluation (the prefill's at random, without the policy)."""
    plan = Schedule(cfg, episode_steps, steps)
    env_s = (steps + plan.eval_steps) / cfg.action_repeat / decisions_per_s
    policy_decisions = (steps - plan.prefill + plan.eval_steps) / cfg.action_repeat
    n_envs = len(cfg.tasks) * cfg.envs_per_task
    return (plan.updates * update_s + env_s + policy_decisions * policy_s / n_envs) / 3600


class Schedule:
    """The environment steps and updates of `steps` environment steps of a run (ftlkit.training.train):
    the prefill, then rounds of updates_per_round(cfg) updates and a collection of at least
    steps_per_round(cfg) environment steps, in passes of one episode in every environment;
    evaluations every eval_every steps. episode_steps: each task's environment steps per
    episode, by default its time limit (halfcheetah's episodes always last it)."""

    def __init__(self, cfg: Config, episode_steps: dict[str, float] | None, steps: int):
        lengths = episode_steps or {t: cfg.time_limit for t in cfg.tasks}
        self.one_pass = cfg.envs_per_task * sum(lengths[t] for t in cfg.tasks)  # an episode in every env
        self.prefill = self.collected(prefill_steps(cfg))
        self.updates = (steps - self.prefill) / self.collected(steps_per_round(cfg)) * updates_per_round(cfg)
        self.eval_steps = steps / cfg.eval_every * math.ceil(cfg.eval_episodes / cfg.envs_per_task) * self.one_pass

    def collected(self, min_steps: int) -> float:
        """Environment steps of one ftlkit.training.train.collect: passes over all environments, at least one."""
        return max(1, math.ceil(min_steps / self.one_pass)) * self.one_pass


def real_run(cfg: Config, decisions: int) -> dict[str, float]:
    """A real training run of REAL_RUN_TASK (cfg's profile and budget): its measured hours per 1e6
    environment steps, timed from its first to its last training round (train.csv's wall_s), so
    that start-up and prefill are left out; beside it, the projection for the same task."""
    with tempfile.TemporaryDirectory() as out:
        train(cfg, out, progress=False)
        log = pd.read_csv(Path(out) / TRAIN_FILE)
    seconds, steps = log["wall_s"].iloc[-1] - log["wall_s"].iloc[0], log["step"].iloc[-1] - log["step"].iloc[0]
    update_s = float(log["update_s"].iloc[1:].median())  # the first round includes warm-up
    agent = build_agent(cfg)
    projected = projected_hours(
        cfg, update_s, throughput(task_specs(cfg), decisions, parallel=False), policy_timing(agent, 1)
    )
    return {
        "real_run_task": cfg.tasks[0],
        "real_run_steps": int(steps),
        "real_run_update_s": update_s,
        "real_run_hours_per_1e6_steps": seconds / steps * 1e6 / 3600,
        "real_run_projected_hours": projected,
    }


def machine(profile: str, tasks: list[str], cfg: Config) -> dict:
    """The process's settings for cfg (ftlkit.cpu.configure) and what it runs on: the CPU, the
    instruction set torch's own kernels use, and the limit set by --isa (None: the CPU as it is)."""
    return {
        "profile": profile,
        "tasks": tasks,
        **cpu.configure(cfg.threads, cfg.malloc_keep, resolve_device(cfg.device)),
        "cpu": cpu_model(),
        "cpu_kernels": torch.backends.cpu.get_cpu_capability(),
        "isa_limit": cpu.isa_limit(),
        "torch": torch.__version__,
    }


def ops_run(profile: str, tasks: list[str], overrides: dict, repeats: int = 3, warmup: int = 2) -> dict:
    """--ops: one eager update by part and operator (ftlkit.investigations.opsprofile) beside the median seconds
    of `repeats` uninstrumented ones, and on a CPU the oneDNN kernels that ran."""
    from ftlkit.investigations import opsprofile

    cfg = make_config(profile, {"tasks": tasks, **overrides})
    result = machine(profile, tasks, cfg)
    torch.manual_seed(0)
    agent = build_agent(dataclasses.replace(cfg, compile=False))
    with tempfile.TemporaryDirectory() as folder:
        sample = replay_batches(cfg, agent, folder, np.random.default_rng(0))
        batches = iter([sample() for _ in range(warmup + repeats + 2)])  # sampled before any timing
        times = timed_updates(agent, lambda: next(batches), warmup, repeats)
        profile_ = opsprofile.profile_update(agent, next(batches))
        kernels = opsprofile.onednn_kernels(agent, next(batches)) if agent.device.type == "cpu" else None
    return {
        **result,
        "update_s": statistics.median(times),
        "parts": opsprofile.part_table(profile_),
        "operators": opsprofile.operator_table(profile_),
        "onednn": None if kernels is None else [[*k, n] for k, n in sorted(kernels.items())],
        "precision": str(agent.dtype).replace("torch.", ""),
        "device": str(agent.device),
    }


def run(profile: str, tasks: list[str], decisions: int, repeats: int, overrides: dict, real_run_steps: int = 0) -> dict:
    cfg = make_config(profile, {"tasks": tasks, **overrides})
    run_cfg = None
    if real_run_steps:
        if real_run_steps < 2 * cfg.train_every:
            raise ConfigError(
                f"real-run: at least 2 x train_every = {2 * cfg.train_every} environment steps "
                f"(two training rounds to time between); got {real_run_steps}"
            )
        run_cfg = make_config(profile, {**overrides, "tasks": [REAL_RUN_TASK], "steps": cfg.prefill + real_run_steps})
    result = machine(profile, tasks, cfg)
    result.update(env_rates(cfg, decisions))
    result["parallel_speedup"] = result["decisions_per_s_parallel"] / result["decisions_per_s_serial"]
    timing = update_timing(cfg, repeats)
    device = torch.device(timing.pop("device"))
    on_cpu = f"cpu ({cpu.cpu_label(result)})"
    result["device"] = torch.cuda.get_device_name(device) if device.type == "cuda" else on_cpu
    result["precision"] = timing.pop("dtype")
    result.update(timing)
    result["achieved_flops"] = result["flops_per_update"] / result["update_s"]
    result["peak_flops_fp32"] = matmul_peak(torch.float32, device)
    result["peak_flops_bf16"] = matmul_peak(torch.bfloat16, device)
    peak = result["peak_flops_bf16"] if result["precision"] in ("bfloat16", "float16") else result["peak_flops_fp32"]
    result["utilization"] = result["achieved_flops"] / peak
    result["peak_memory_mb"] = peak_memory_mb(device)
    result["hours_per_1e6_steps"] = projected_hours(
        cfg, result["update_s"], result["decisions_per_s_parallel"], result["policy_s_per_step"]
    )
    single = dataclasses.replace(cfg, tasks=tasks[:1], envs_per_task=1)  # a target or baseline run
    result["hours_per_1e6_steps_single_task"] = projected_hours(
        single, result["update_s"], result[f"decisions_per_s_{tasks[0]}"], result["policy_s_per_step"]
    )
    if run_cfg is not None:
        result.update(real_run(run_cfg, decisions))
    return result


def report(result: dict) -> str:
    g = 1e9
    lines = [
        f"device {result['device']}, precision {result['precision']}, threads {result['threads']}, "
        f"malloc {'keeps freed memory' if result['malloc_keep'] else 'as the system has it'}, "
        f"profile {result['profile']}, tasks {'+'.join(result['tasks'])}",
        *[
            f"  env {k.removeprefix('decisions_per_s_')}: {v:.0f} decisions/s"
            for k, v in result.items()
            if k.startswith("decisions_per_s_") and k not in ("decisions_per_s_serial", "decisions_per_s_parallel")
        ],
        f"  collection: serial {result['decisions_per_s_serial']:.0f}, "
        f"parallel {result['decisions_per_s_parallel']:.0f}"
        f" decisions/s ({result['parallel_speedup']:.2f}x)",
        f"  update: {result['update_s']:.3f} s (median of {len(result['update_s_all'])}), "
        f"{result['flops_per_update'] / g:.1f} GFLOP, {result['achieved_flops'] / g:.1f} GFLOP/s",
        f"  matmul peak: fp32 {result['peak_flops_fp32'] / g:.0f}, bf16 {result['peak_flops_bf16'] / g:.0f} GFLOP/s; "
        f"utilization {100 * result['utilization']:.1f}% of the {result['precision']} peak",
        f"  policy step: {1000 * result['policy_s_per_step']:.2f} ms; peak memory {result['peak_memory_mb']:.0f} MB",
        f"  dispatched (eager): {result['kernels_per_update']} operators per update, "
        f"{result['kernels_per_decision']} per decision; {result['host_syncs_per_update']} host syncs per update",
        f"  projected: {result['hours_per_1e6_steps']:.2f} hours per 1e6 environment steps "
        f"({'+'.join(result['tasks'])}; {result['hours_per_1e6_steps_single_task']:.2f} "
        f"for {result['tasks'][0]} alone)",
    ]
    if "real_run_task" in result:
        lines.append(
            f"  real run ({result['real_run_task']}, {result['real_run_steps']} steps after prefill): "
            f"{result['real_run_hours_per_1e6_steps']:.2f} hours per 1e6 environment steps "
            f"(projected for it: {result['real_run_projected_hours']:.2f}; "
            f"{result['real_run_update_s']:.3f} s per update)"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from ftlkit.config import parse_set

    parser = argparse.ArgumentParser(prog="python -m ftlkit.investigations.bench", description=__doc__)
    parser.add_argument("--profile", default="paper", help="paper | cpu | smoke or a YAML path")
    parser.add_argument("--tasks", default=",".join(BENCH_TASKS), help="the task set to collect from")
    parser.add_argument("--decisions", type=int, default=2000, help="decisions per env-throughput measurement")
    parser.add_argument("--repeats", type=int, default=5, help="timed updates (median reported)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a config key")
    parser.add_argument(
        "--real-run",
        type=int,
        default=0,
        metavar="STEPS",
        help=f"also train {REAL_RUN_TASK} for STEPS environment steps after prefill and "
        "time it (at least 2 x train_every)",
    )
    parser.add_argument("--json", default=None, help="also write the figures to this JSON file")
    parser.add_argument(
        "--ops",
        action="store_true",
        help="only time one update by part and operator (and list its oneDNN kernels on a CPU)",
    )
    parser.add_argument(
        "--isa",
        choices=sorted(cpu.ISA_LIMITS),
        default=None,
        help="run as on a CPU with only this instruction set: torch's kernels, oneDNN and MKL "
        "limited to it (precision auto then takes float32 where it has no bf16)",
    )
    parser.add_argument(
        "--page-faults",
        action="store_true",
        help="only count the page faults of six forward and backward rounds, with and without malloc_keep",
    )
    args = parser.parse_args(argv)
    if args.page_faults:
        for mode, faults in page_faults().items():
            print(f"page faults per round, malloc {mode}: {' '.join(map(str, faults))}")
        return
    if args.isa and cpu.isa_limit() != args.isa:
        # The libraries read their limits as they load: the benchmark runs again in a process that has them.
        command = [sys.executable, "-m", "ftlkit.investigations.bench", *(sys.argv[1:] if argv is None else argv)]
        sys.exit(cpu.run_limited(args.isa, command))
    try:
        if args.ops:
            result = ops_run(args.profile, args.tasks.split(","), parse_set(args.set))
        else:
            result = run(
                args.profile, args.tasks.split(","), args.decisions, args.repeats, parse_set(args.set), args.real_run
            )
    except ConfigError as err:
        print(one_line(err), file=sys.stderr)
        sys.exit(2)
    if args.ops:
        from ftlkit.investigations import opsprofile

        print(opsprofile.report(result))
    else:
        print(report(result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    main()
