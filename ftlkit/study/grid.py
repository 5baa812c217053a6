"""Grids (params/grid.yaml): a section checked and expanded into its runs, sources first and the report last."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ftlkit import paper
from ftlkit.config import _number, make_config, read_yaml
from ftlkit.errors import ConfigError
from ftlkit.paths import REPO
from ftlkit.study.gate import check_gate
from ftlkit.study.spec import (
    NOTEBOOKS,
    OTHER_RESOURCES,
    REPORT_RESOURCES,
    RunSpec,
    check_resources,
    check_run,
    is_number,
)
from ftlkit.transfer.plans import DEFAULT_PLAN

GRID = REPO / "params" / "grid.yaml"
GRID_KEYS = (
    "targets",
    "omegas",
    "seeds",
    "omega_seeds",
    "source_seed",
    "source_seeds",
    "source_gate",
    "source_steps",
    "target_steps",
    "baseline",
    "report",
    "overrides",
    "source_overrides",
    "resources",
    "results",
    "max_parallel",
)
OPTIONAL_GRID_KEYS = (
    "omega_seeds",
    "source_seed",
    "source_seeds",
    "source_gate",
    "report",
    "overrides",
    "source_overrides",
    "resources",
    "results",
    "max_parallel",
)
# What a run asks of Ray when its grid section has no `resources`; num_gpus 'auto': 1 where the
# cluster has a GPU, else 0. The report always asks for 1 CPU.
DEFAULT_RESOURCES = {
    "paper": {"num_cpus": 4, "num_gpus": "auto"},
    "cpu": {"num_cpus": 2, "num_gpus": 0},
    "smoke": {"num_cpus": 1, "num_gpus": 0},
}


def load_grid(grid: Mapping | str | Path, profile: str) -> dict[str, Any]:
    """The section `profile` of a grid (a mapping or a YAML path), with every key checked."""
    grids = read_yaml(grid, "grid") if isinstance(grid, (str, Path)) else grid
    if profile not in grids:
        raise ConfigError(f"profile: grid has no section '{profile}'; allowed: {', '.join(grids)}")
    section = dict(grids[profile])
    unknown = sorted(set(section) - set(GRID_KEYS))
    if unknown:
        raise ConfigError(f"grid {profile}: unknown key(s) {', '.join(unknown)}; allowed: {', '.join(GRID_KEYS)}")
    missing = [k for k in GRID_KEYS if k not in section and k not in OPTIONAL_GRID_KEYS]
    if missing:
        raise ConfigError(f"grid {profile}: missing key(s) {', '.join(missing)}")
    targets = section["targets"]
    if not isinstance(targets, Mapping) or not targets:
        raise ConfigError(f"grid {profile}: targets must map each target task to a list of source sets")
    for target, sets in targets.items():
        if not isinstance(sets, list) or not all(isinstance(s, list) and len(s) > 1 for s in sets):
            raise ConfigError(f"grid {profile}: targets.{target} must be a list of source sets of 2 or more tasks")
    checks = {
        "omegas": ("numbers in [0, 1]", lambda v: is_number(v) and 0 <= v <= 1),
        "seeds": ("integers >= 0", lambda v: is_number(v, integer=True) and v >= 0),
    }
    for key, (what, ok) in checks.items():
        values = section[key]
        if not isinstance(values, list) or not values or not all(ok(v) for v in values):
            raise ConfigError(f"grid {profile}: {key} must be a non-empty list of {what}; got {values!r}")
    _check_omega_seeds(section, profile, checks)
    section["source_seeds"] = _source_seeds(section, profile, checks)
    section.pop("source_seed", None)  # one key for the source seeds: the checked section loads again
    section["source_gate"] = check_gate(
        section.get("source_gate"), [s for sets in targets.values() for s in sets], f"grid {profile}"
    )
    if not isinstance(section["baseline"], bool):
        raise ConfigError(f"grid {profile}: baseline must be true or false")
    if not isinstance(section.get("results", ""), str):
        raise ConfigError(f"grid {profile}: results must be a folder path (relative to the project root)")
    max_parallel = section.get("max_parallel", 1)
    if not (is_number(max_parallel, integer=True) and max_parallel >= 1):
        raise ConfigError(f"grid {profile}: max_parallel must be an integer >= 1; got {max_parallel!r}")
    for key in ("report", "overrides", "source_overrides"):
        if not isinstance(section.get(key, {}), Mapping):
            raise ConfigError(f"grid {profile}: {key} must be a mapping of names to values")
    section["resources"] = check_resources(
        section.get("resources", DEFAULT_RESOURCES.get(profile, OTHER_RESOURCES)), f"grid {profile}: resources"
    )
    return section


def _check_omega_seeds(section: Mapping, profile: str, checks: Mapping) -> None:
    """omega_seeds: further omegas, each with its own seeds; an omega is in `omegas` or here, not both."""
    extra = section.get("omega_seeds", {})
    (omega_what, omega_ok), (seeds_what, seeds_ok) = checks["omegas"], checks["seeds"]
    if not isinstance(extra, Mapping) or not all(omega_ok(omega) for omega in extra):
        raise ConfigError(
            f"grid {profile}: omega_seeds must map omegas ({omega_what}) to their seeds, "
            f"e.g. {{0.1: [0, 1, 2]}}; got {extra!r}"
        )
    twice = sorted(set(extra) & set(section["omegas"]))
    if twice:
        raise ConfigError(f"grid {profile}: omega_seeds: omega {twice} is in omegas too; name it in one of the two")
    for omega, seeds in extra.items():
        if not isinstance(seeds, list) or not seeds or not all(seeds_ok(s) for s in seeds):
            raise ConfigError(
                f"grid {profile}: omega_seeds.{omega} must be a non-empty list of {seeds_what}; got {seeds!r}"
            )


def _source_seeds(section: Mapping, profile: str, checks: Mapping) -> list[int]:
    """The source seeds of a section: `source_seed` (one source per set) or `source_seeds` (several), not both."""
    if ("source_seed" in section) == ("source_seeds" in section):
        raise ConfigError(f"grid {profile}: give one of source_seed (an integer) or source_seeds (a list)")
    seeds = section["source_seeds"] if "source_seeds" in section else [section["source_seed"]]
    what, ok = checks["seeds"]
    if not isinstance(seeds, list) or not seeds or not all(ok(s) for s in seeds) or len(set(seeds)) < len(seeds):
        raise ConfigError(f"grid {profile}: source_seeds must be a non-empty list of distinct {what}; got {seeds!r}")
    return seeds


def source_seed_of(seed: int, source_seeds: list[int]) -> int:
    """The source seed that a transfer of seed `seed` draws from: source_seeds[seed mod their number]
    (two sources: even seeds from the first, odd seeds from the second)."""
    return source_seeds[seed % len(source_seeds)]


def _omega_seeds(section: Mapping) -> dict[float, list[int]]:
    """Each omega of a checked section with its seeds: `omegas` with `seeds`, then `omega_seeds`."""
    return {**dict.fromkeys(section["omegas"], section["seeds"]), **section.get("omega_seeds", {})}


def _source_name(tasks: Iterable[str], seed: int) -> str:
    return f"source_{'+'.join(tasks)}_s{seed}"


def _run(
    name: str,
    kind: str,
    parameters: dict[str, Any],
    depends_on: Iterable[str] = (),
    tasks: Iterable[str] = (),
    omega: float | None = None,
    overrides: Mapping[str, Any] | None = None,
    resources: Mapping[str, Any] = OTHER_RESOURCES,
    gate: Mapping[str, Any] | None = None,
) -> RunSpec:
    """A run of `kind` whose notebook writes into the folder `name` (the report: the study folder)."""
    out = "." if kind == "report" else name
    parameters = {**parameters, "root" if kind == "report" else "out": out}
    if kind != "report":
        parameters["progress"] = False
        if overrides:
            parameters["overrides"] = dict(overrides)
    return RunSpec(
        name,
        kind,
        tuple(tasks),
        omega,
        DEFAULT_PLAN if kind == "transfer" else None,
        parameters.get("seed"),
        parameters.get("steps"),
        tuple(depends_on),
        NOTEBOOKS[kind],
        parameters,
        out,
        dict(REPORT_RESOURCES if kind == "report" else resources),
        None if gate is None else dict(gate),
    )


def expand(grid: Mapping | str | Path, profile: str) -> list[RunSpec]:
    """The runs of a grid section in dependency order: sources, then per target and seed its baseline
    and transfers, then the report. Every run's config and notebook parameters are checked here."""
    section = load_grid(grid, profile)
    common = {"profile": profile}
    every = {"overrides": section.get("overrides"), "resources": section["resources"]}
    source_every = {**every, "overrides": {**(section.get("overrides") or {}), **section.get("source_overrides", {})}}
    sources: dict[tuple[frozenset[str], int], RunSpec] = {}
    runs: list[RunSpec] = []
    source_seeds = section["source_seeds"]
    omega_seeds = _omega_seeds(section)
    every_seed = dict.fromkeys([*section["seeds"], *(s for seeds in omega_seeds.values() for s in seeds)])
    for target, sets in section["targets"].items():
        for tasks in sets:
            for seed in source_seeds:
                key = (frozenset(tasks), seed)
                if key not in sources:
                    sources[key] = _run(
                        _source_name(tasks, seed),
                        "source",
                        {**common, "tasks": list(tasks), "steps": section["source_steps"], "seed": seed},
                        tasks=tasks,
                        gate=section["source_gate"],
                        **source_every,
                    )
        for s in every_seed:  # seed by seed: a study stopped part-way has comparable conditions
            if section["baseline"] and s in section["seeds"]:
                runs.append(
                    _run(
                        f"baseline_{target}_s{s}",
                        "baseline",
                        {**common, "tasks": [target], "steps": section["target_steps"], "seed": s},
                        tasks=[target],
                        **every,
                    )
                )
            for tasks in sets:
                source = sources[(frozenset(tasks), source_seed_of(s, source_seeds))]
                runs += [
                    _run(
                        f"transfer_{target}_from_{'+'.join(source.tasks)}_w{omega:g}_s{s}",
                        "transfer",
                        {
                            **common,
                            "source": source.out,
                            "target": target,
                            "omega": omega,
                            "plan": DEFAULT_PLAN,
                            "steps": section["target_steps"],
                            "seed": s,
                        },
                        depends_on=[source.name],
                        tasks=[target],
                        omega=omega,
                        **every,
                    )
                    for omega, seeds in omega_seeds.items()
                    if s in seeds
                ]
    runs = list(sources.values()) + runs
    runs.append(_run("report", "report", section.get("report", {}), depends_on=[r.name for r in runs]))
    for run in runs:
        check_run(run)
    return runs


def omega_ablation(
    target: str,
    source_sets: list[list[str]] | None = None,
    omegas: Iterable[float] = paper.OMEGAS,
    seeds: Iterable[int] = tuple(range(paper.SEEDS)),
    profile: str = "smoke",
    source_steps: int | None = None,
    target_steps: int | None = None,
    report: Mapping[str, Any] | None = None,
) -> list[RunSpec]:
    """The runs of an omega sweep of one target: its source sets (default: the paper's 2, 3 and
    4-task sets), each omega and seed, the baseline; budgets default to the profile's steps."""
    if source_sets is None:
        if target not in paper.SOURCE_SETS:
            raise ConfigError(
                f"target: '{target}' has no paper source sets; allowed: {', '.join(paper.SOURCE_SETS)} "
                f"or give source_sets"
            )
        source_sets = paper.source_sets(target)
    steps = make_config(profile).steps
    section = {
        "targets": {target: source_sets},
        "omegas": list(omegas),
        "seeds": list(seeds),
        "source_seed": 0,
        "source_steps": steps if source_steps is None else source_steps,
        "target_steps": steps if target_steps is None else target_steps,
        "baseline": True,
        "report": dict(report or {}),
    }
    return expand({profile: section}, profile)


def report_run(grid: Mapping | str | Path, profile: str) -> RunSpec:
    """The report run of a grid section alone (its parameters from the section's `report`)."""
    return _run("report", "report", load_grid(grid, profile).get("report", {}))


def grid_with(grid: Mapping | str | Path, profile: str, overrides: Mapping[str, Any]) -> dict[str, Any]:
    """The grid (a mapping or a YAML path) with keys of section `profile` replaced for one invocation
    (`study --set seeds=[0,1] --set target_steps=2e4`); load_grid checks the values as the file's.
    A number written as text (2e4) is a number; source_seed and source_seeds replace each other."""
    grids = dict(read_yaml(grid, "grid") if isinstance(grid, (str, Path)) else grid)
    unknown = sorted(set(overrides) - set(GRID_KEYS))
    if unknown:
        raise ConfigError(f"--set: unknown grid key(s) {', '.join(unknown)}; allowed: {', '.join(GRID_KEYS)}")
    if profile not in grids or not overrides:
        return grids
    section = {
        k: v
        for k, v in grids[profile].items()
        if not ({k, *overrides} >= {"source_seed", "source_seeds"} and k not in overrides)
    }
    grids[profile] = {**section, **{k: _text_number(v) for k, v in overrides.items()}}
    return grids


def _text_number(value: Any) -> Any:
    """A budget written as text is a number: '2e4' -> 20000 (YAML 1.1 reads it as text); other values as given."""
    value = _number(value) if isinstance(value, str) else value
    return int(value) if isinstance(value, float) and value.is_integer() else value
