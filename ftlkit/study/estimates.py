"""What a study needs (--dry-run): its runs, environment steps, updates, hours and memory."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ftlkit.config import make_config
from ftlkit.errors import ConfigError
from ftlkit.study.execute import is_up_to_date
from ftlkit.study.spec import RunSpec, dependency_order, is_number, planned_config, run_memory
from ftlkit.training import memory

# Hours per 1e6 environment steps when no benchmark JSON is given (--bench). cpu and smoke:
# `python -m ftlkit.investigations.bench --profile cpu|smoke` on this project's 2-core CPU machine, under load
# (17.8 and 12.3). paper: not measured here; Hafner et al. (Dreamer, 2020) report about 3 hours
# per 1e6 environment steps on one V100 GPU.
# cpu-halfcheetah and cpu-walker2d train cpu's model on cpu's schedule (the halfcheetah study's
# 5e4-step runs took 49 to 65 min at 1 thread, 2 at a time: 16 to 22 hours per 1e6).
HOURS_PER_1E6_STEPS = {"paper": 3.0, "cpu": 18.0, "cpu-halfcheetah": 18.0, "cpu-walker2d": 18.0, "smoke": 12.0}


def missing(runs: Iterable[RunSpec], root: str | Path) -> list[str]:
    """The names of the runs (the report aside) whose folders below root are not complete."""
    runs = list(runs)
    by_name = {r.name: r for r in runs}
    return [r.name for r in runs if r.kind != "report" and not is_up_to_date(r, Path(root), by_name)]


def collect(runs: Iterable[RunSpec], root: str | Path):
    """ftlkit.analysis.load_evals of root, restricted to the complete runs of this study."""
    from ftlkit.analysis import load_evals

    names = {r.name for r in runs}
    evals = load_evals(root)
    evals = evals[[Path(folder).name in names for folder in evals["run"]]].reset_index(drop=True)
    if evals.empty:
        raise ConfigError(f"root: none of the {len(names)} runs is complete below {root}")
    return evals


def hours_per_1e6_steps(profile: str, bench: str | Path | None = None) -> tuple[float | None, str]:
    """The projected hours per 1e6 environment steps of a run of `profile`, and where the figure is from:
    the JSON of `python -m ftlkit.investigations.bench --json FILE` (its hours_per_1e6_steps), else
    HOURS_PER_1E6_STEPS."""
    if bench is not None:
        path = Path(bench)
        try:
            data = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            raise ConfigError(f"bench: cannot read {path}: {err}") from None
        rate = data.get("hours_per_1e6_steps") if isinstance(data, dict) else None
        if not (is_number(rate) and rate > 0):
            raise ConfigError(
                f"bench: {path} has no positive hours_per_1e6_steps; write it with "
                f"python -m ftlkit.investigations.bench --profile {profile} --json FILE"
            )
        note = f"measured: the benchmark {path}, profile {data.get('profile')} on {data.get('device', '?')}"
        if data.get("profile") != profile:
            note += f"; it measured profile {data.get('profile')}, not {profile}"
        return float(rate), note
    if profile in HOURS_PER_1E6_STEPS:
        return HOURS_PER_1E6_STEPS[profile], (
            f"assumed: no --bench FILE given, the constant table "
            f"study.HOURS_PER_1E6_STEPS; measure with python -m ftlkit.investigations.bench "
            f"--profile {profile} --json FILE"
        )
    return (
        None,
        f"no figure for profile {profile}: give --bench FILE (python -m ftlkit.investigations.bench --json FILE)",
    )


def _rates(runs: Iterable[RunSpec], bench: str | Path | None) -> dict[str, tuple[float | None, str]]:
    profiles = dict.fromkeys(str(r.parameters["profile"]) for r in runs if r.kind != "report")
    return {profile: hours_per_1e6_steps(profile, bench) for profile in profiles}


def run_hours(runs: Iterable[RunSpec], bench: str | Path | None = None) -> dict[str, float | None]:
    """Each run's estimated run-hours (its environment steps x its profile's hours per 1e6), the report
    aside; None where no figure is known. The study's bar counts them done and left."""
    runs = [r for r in runs if r.kind != "report"]
    rates = _rates([r for r in runs if "profile" in r.parameters], bench)
    rate = {r.name: rates.get(str(r.parameters.get("profile")), (None,))[0] for r in runs}
    return {r.name: None if (hours := rate[r.name]) is None else r.budget / 1e6 * hours for r in runs}


def estimate(runs: Iterable[RunSpec], bench: str | Path | None = None) -> list[dict[str, Any]]:
    """Per kind: runs, environment steps, gradient updates (~ steps / train_every x train_steps) and
    hours (steps x the profile's hours per 1e6 environment steps; None where no figure is known)."""
    runs = list(runs)
    rates = _rates(runs, bench)
    rows: dict[str, dict[str, Any]] = {}
    for run in runs:
        if run.kind == "report":
            continue
        profile = str(run.parameters["profile"])
        cfg = make_config(profile, run.parameters.get("overrides") or {})
        row = rows.setdefault(run.kind, {"kind": run.kind, "runs": 0, "env_steps": 0, "updates": 0, "hours": 0.0})
        row["runs"] += 1
        row["env_steps"] += run.budget
        row["updates"] += run.budget // cfg.train_every * cfg.train_steps
        rate = rates[profile][0]
        row["hours"] = None if rate is None or row["hours"] is None else row["hours"] + run.budget / 1e6 * rate
    return list(rows.values())


def longest_chain(runs: Iterable[RunSpec]) -> int:
    """The most environment steps along a chain of dependencies (a source, then a transfer), the report aside."""
    chain: dict[str, int] = {}
    for run in dependency_order(runs):
        if run.kind != "report":
            chain[run.name] = run.budget + max((chain[d] for d in run.depends_on), default=0)
    return max(chain.values(), default=0)


def check_max_parallel(max_parallel: int | None) -> None:
    """Refuse a number of runs at a time below 1 (None: the default of the backend)."""
    if max_parallel is not None and max_parallel < 1:
        raise ConfigError(f"max_parallel: must be at least 1; got {max_parallel}")


def describe(runs: list[RunSpec], bench: str | Path | None = None, max_parallel: int | None = None) -> str:
    """The runs, their dependencies and the compute they need, as text (--dry-run)."""
    check_max_parallel(max_parallel)
    lines = [f"{len(runs)} runs:"]
    for run in runs:
        after = f"  after {', '.join(run.depends_on)}" if run.depends_on and run.kind != "report" else ""
        budget = f"  {run.steps:,} env steps" if run.steps else "  after every run"
        gate = (
            f"  gate: {run.gate['task']} above {run.gate['above']:g} over the last {run.gate['last']:g}"
            if run.gate
            else ""
        )
        lines.append(f"  {run.kind:8s} {run.name}{budget}{after}{gate}")
    rates = _rates(runs, bench)
    lines.append("compute (updates ~ env steps / train_every x train_steps; run-hours = env steps x hours per 1e6):")
    for profile, (rate, source) in rates.items():
        lines.append(
            f"  profile {profile}: {'?' if rate is None else f'{rate:.3g}'} hours per 1e6 env steps ({source})"
        )
    total: dict[str, Any] = {"runs": 0, "env_steps": 0, "updates": 0, "hours": 0.0}
    for row in estimate(runs, bench):
        lines.append(
            f"  {row['kind']:8s} {row['runs']:4d} runs  {row['env_steps']:>14,} env steps  "
            f"{row['updates']:>12,} updates  {_hours(row['hours'])}"
        )
        total = {k: None if total[k] is None or row[k] is None else total[k] + row[k] for k in total}
    lines.append(
        f"  {'total':8s} {total['runs']:4d} runs  {total['env_steps']:>14,} env steps  "
        f"{total['updates']:>12,} updates  {_hours(total['hours'])}"
    )
    rate = next(iter(rates.values()))[0] if len(rates) == 1 else None
    if rate is not None:
        chain = longest_chain(runs) / 1e6 * rate
        lines.append(
            f"  the longest dependency chain: {chain:,.1f} hours, the least wall-clock time (every run "
            f"with its own slot)"
        )
        if max_parallel and total["hours"] is not None:
            least = max(chain, total["hours"] / max_parallel)
            lines.append(f"  with {max_parallel} runs at a time: at least {least:,.1f} hours ({least / 24:,.1f} days)")
    return "\n".join(lines + memory_lines(runs, max_parallel))


def memory_lines(runs: list[RunSpec], max_parallel: int | None = None) -> list[str]:
    """describe's memory section: the largest run of each kind, and the runs at a time against this machine."""
    needs = {run.name: run_memory(run) for run in runs if run.kind != "report"}
    lines = ["memory (a run's replay at its end plus its model state, ftlkit.training.memory):"]
    for kind in dict.fromkeys(run.kind for run in runs if run.kind != "report"):
        largest = max((run for run in runs if run.kind == kind), key=lambda run: needs[run.name])
        cfg = planned_config(largest)
        replay = 0 if cfg is None else memory.replay_bytes(cfg)  # a notebook of one's own: no ftlkit run
        lines.append(
            f"  {kind:8s} up to {memory.size_text(needs[largest.name])} a run (replay {memory.size_text(replay)}: "
            f"{largest.name})"
        )
    at_once = sum(sorted(needs.values(), reverse=True)[: max_parallel or 1])
    lines.append(
        f"  with {max_parallel or 1} run(s) at a time: up to {memory.size_text(at_once)}; this machine has "
        f"{memory.size_text(memory.available_bytes())} available"
    )
    return lines


def _hours(hours: float | None) -> str:
    if hours is None:
        return "? run-hours"
    return f"{hours:,.1f} run-hours" + (f" ({hours / 24:,.1f} days)" if hours >= 48 else "")


def runs_json(runs: Iterable[RunSpec]) -> list[dict[str, Any]]:
    """The runs as plain data (--json): every RunSpec field."""
    return [dataclasses.asdict(run) for run in runs]
