"""Conditions (the runs that differ only in their seed): their labels and the paper's order."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import pandas as pd

from ftlkit import paper
from ftlkit.transfer.plans import DEFAULT_PLAN

CONDITION_COLUMNS = [
    "target",
    "task",
    "kind",
    "plan",
    "omega",
    "omega_dynamics",
    "n_sources",
    "source_tasks",
    "steps",
    "profile",
]
RUN_CONDITION_COLUMNS = [c for c in CONDITION_COLUMNS if c != "task"]  # of load_runs: a target run's task is its target
KIND_ORDER = {"transfer": 0, "baseline": 1, "source": 2}


def omega_label(omega: float) -> str:
    """0.0, 0.2, 0.25 as the paper writes them."""
    text = f"{omega:g}"
    return text if "." in text else text + ".0"


def condition_label(
    kind: str, omega: float, n_sources: int, plan: str | None = DEFAULT_PLAN, omega_dynamics: float = math.nan
) -> str:
    """'baseline', 'source' or e.g. 'transfer ω=0.2 (2 tasks)'; a plan other than 'paper' is named."""
    if kind != "transfer":
        return kind
    parts = ["transfer"] + ([plan] if isinstance(plan, str) and plan != DEFAULT_PLAN else [])
    parts += [
        f"{name}={omega_label(value)}"
        for name, value in (("ω", omega), ("ω_dyn", omega_dynamics))
        if not pd.isna(value)
    ]
    return " ".join(parts) + f" ({n_sources} task{'' if n_sources == 1 else 's'})"


def row_label(condition: dict) -> str:
    """condition_label of a mapping with the CONDITION_COLUMNS."""
    keys = ("kind", "omega", "n_sources", "plan", "omega_dynamics")
    return condition_label(*(condition[k] for k in keys))


def column_label(kind: str, n_sources: int) -> str:
    """Table column of a condition: 'Baseline' or e.g. '2 Tasks'."""
    if kind == "baseline":
        return "Baseline"
    return f"{n_sources} Task{'' if n_sources == 1 else 's'}"


def target_rank(target: str) -> int:
    """Position of a target in the paper's tables (unknown targets last)."""
    return paper.TARGETS.index(target) if target in paper.TARGETS else len(paper.TARGETS)


def ordered_targets(targets: Iterable[str]) -> list[str]:
    """Distinct targets in the paper's order."""
    return sorted(set(targets), key=lambda t: (target_rank(t), t))


def ordered_columns(columns: Iterable[str]) -> list[str]:
    """Distinct table columns: '1 Task', '2 Tasks', ... then 'Baseline'."""
    return sorted(set(columns), key=lambda c: (c == "Baseline", 0 if c == "Baseline" else int(c.split()[0])))


def sort_conditions(frame: pd.DataFrame, then: Sequence[str] = ()) -> pd.DataFrame:
    """Rows in the paper's order: target, then transfer (by omega and sources) before the baseline, then `then`."""
    if frame.empty:
        return frame.reset_index(drop=True)
    ranked = frame.assign(_t=frame["target"].map(target_rank), _k=frame["kind"].map(KIND_ORDER))
    by = ["_t", "target", "task", "_k", "plan", "omega", "omega_dynamics", "n_sources", "source_tasks", *then]
    return ranked.sort_values(by, na_position="last").drop(columns=["_t", "_k"]).reset_index(drop=True)
