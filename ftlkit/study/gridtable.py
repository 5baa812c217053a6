"""docs/studies.md's table of the grid sections, made from params/grid.yaml (`python -m
ftlkit.study.gridtable` rewrites it between its markers; tests/test_study_cli.py checks it)."""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping
from pathlib import Path

from ftlkit import paper
from ftlkit.config import read_yaml
from ftlkit.paths import REPO
from ftlkit.study.grid import GRID, expand, load_grid

DOC = REPO / "docs" / "studies.md"
TABLE_START, TABLE_END = (
    "<!-- the grid sections: python -m ftlkit.study.gridtable -->",
    "<!-- end of the grid sections -->",
)
HEADER = (
    "| grid | targets | source sets | omegas | seeds | source seeds | budgets (source / target) | "
    "runs (sources, baselines, transfers) |\n|---|---|---|---|---|---|---|---|"
)


def steps_text(steps: int) -> str:
    """A budget as the paper writes it: 2e6, 5e4; small ones in full (600)."""
    exponent = len(str(steps)) - 1
    mantissa = steps / 10**exponent
    return f"{mantissa:g}e{exponent}" if steps >= 10_000 and mantissa == int(mantissa) else f"{steps:,}"


def _sets(targets: Mapping[str, list]) -> str:
    if all(target in paper.SOURCE_SETS and sets == paper.source_sets(target) for target, sets in targets.items()):
        return "the paper's 2, 3 and 4-task sets"
    return "; ".join("{" + ", ".join(tasks) + "}" for sets in targets.values() for tasks in sets)


def row(grid: Mapping | str | Path, profile: str) -> str:
    section = load_grid(grid, profile)
    targets = section["targets"]
    extra = section.get("omega_seeds", {})
    omegas = ", ".join(f"{w:g}" for w in section["omegas"]) + (
        f"; {', '.join(f'{w:g}' for w in extra)}" if extra else ""
    )
    seeds = str(len(section["seeds"])) + "".join(f"; {n}" for n in sorted({len(s) for s in extra.values()}))
    kinds = Counter(run.kind for run in expand(grid, profile))
    names = f"all {len(targets)}" if len(targets) == len(paper.SOURCE_SETS) else ", ".join(targets)
    return (
        f"| `{profile}` | {names} | {_sets(targets)} | {omegas} | {seeds} | "
        f"{', '.join(map(str, section['source_seeds']))} | {steps_text(section['source_steps'])} / "
        f"{steps_text(section['target_steps'])} | {kinds['source']}, {kinds['baseline']}, {kinds['transfer']} |"
    )


def render(grid: str | Path = GRID) -> str:
    """The table: one row per section of the grid."""
    return "\n".join([HEADER] + [row(grid, profile) for profile in read_yaml(grid, "grid")])


def with_table(text: str, grid: str | Path = GRID) -> str:
    """docs/studies.md's text with render() between its markers."""
    start, end = text.index(TABLE_START) + len(TABLE_START), text.index(TABLE_END)
    return text[:start] + "\n" + render(grid) + "\n" + text[end:]


if __name__ == "__main__":
    DOC.write_text(with_table(DOC.read_text()))
