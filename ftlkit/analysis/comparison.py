"""Our tables beside the paper's own numbers (ftlkit.paper.RESULTS, paper_results.csv)."""

from __future__ import annotations

import pandas as pd

from ftlkit import paper
from ftlkit.analysis.conditions import target_rank
from ftlkit.errors import ConfigError

IDP_NOTE = "our swing-up reward differs from the authors' unpublished one: scores are not comparable"


def paper_reference(table: str | None = None) -> pd.DataFrame:
    """The paper's numbers (all tables, or one of paper.TABLES): mean ± its pooled std, with a 'column' label
    and 'std_doubt', why that std is doubtful (blank if it is not)."""
    if table is not None and table not in paper.TABLES:
        raise ConfigError(f"table must be one of {paper.TABLES}, got {table!r}")
    ref = pd.read_csv(paper.RESULTS, dtype={"sources": str, "mean": float, "std": float})
    ref = ref.assign(std_doubt=_paper_std_doubts(ref))
    if table is not None:
        ref = ref[ref["table"] == table]
    labels = ["Baseline" if s == "baseline" else f"{s} Tasks" for s in ref["sources"]]
    return ref.assign(column=labels).reset_index(drop=True)


def paper_sweep(target: str, metric: str) -> pd.DataFrame | None:
    """The paper's numbers of a target against omega (paper_reference rows): its Table 3 sweep where the paper
    swept the target (overall performance only), else the two omegas of its main tables, 0.0 and 0.2, of that
    metric, with the baseline once; None for a target that the paper does not have."""
    if target not in paper.TARGETS:
        return None
    sweep = f"sweep_{target}"
    if metric == "overall" and sweep in paper.TABLES:
        return paper_reference(sweep)
    tables = [paper_reference(f"{metric}_omega{omega}").assign(_o=i) for i, omega in enumerate(("0.0", "0.2"))]
    rows = pd.concat(tables, ignore_index=True)
    rows = rows[(rows["target"] == target) & ~((rows["column"] == "Baseline") & (rows["_o"] > 0))]
    return rows.drop(columns="_o").reset_index(drop=True)


def _paper_std_doubts(ref: pd.DataFrame) -> list[str]:
    """A final-table std that repeats the overall table's std of the same cell (omega, target, sources) is
    doubtful: the two tables average different evaluations (7 of the 12 two-task cells do)."""
    overall = {
        (t.removeprefix("overall_"), target, sources): std
        for t, target, sources, std in ref[["table", "target", "sources", "std"]].itertuples(index=False)
        if t.startswith("overall_")
    }
    doubts = []
    for _, row in ref.iterrows():
        twin = overall.get((row["table"].removeprefix("final_"), row["target"], row["sources"]))
        repeats = row["table"].startswith("final_") and twin == row["std"]
        doubts.append("repeats the overall table's std" if repeats else "")
    return doubts


def _comparison_note(row: pd.Series) -> str:
    """Why a row of ours and the paper's may not compare."""
    notes = [IDP_NOTE] if row["target"] == "inverteddoublependulum" else []
    if pd.isna(row["ours_mean"]):
        return "; ".join(notes + ["no runs of ours"])
    if pd.isna(row["paper_mean"]):
        notes.append("not in the paper")
    if row["steps"] != paper.TARGET_STEPS:
        notes.append(f"budgets differ: ours {int(row['steps']):,} env steps, the paper's {paper.TARGET_STEPS:,}")
    if isinstance(row.get("paper_std_doubt"), str) and row["paper_std_doubt"]:
        notes.append(f"the paper's std is doubtful: {row['paper_std_doubt']}")
    if row["n_seeds"] != paper.SEEDS:
        notes.append(f"ours {int(row['n_seeds'])} seeds, the paper's {paper.SEEDS}")
    paper_sources = paper.SOURCE_SETS.get(row["target"], ())[: int(row["n_sources"])]
    if row["column"] != "Baseline" and set(row["source_tasks"].split("+")) != set(paper_sources):
        notes.append(f"source tasks differ: ours {row['source_tasks']}, the paper's {'+'.join(paper_sources)}")
    return "; ".join(notes)


def comparison_table(ours_numeric: pd.DataFrame, table: str) -> pd.DataFrame:
    """Ours (paper_table_numeric / omega_table_numeric) beside one of the paper's tables, with a 'note' per row.

    ours_std is across seeds (ddof=1), ours_pooled_std and paper_std are pooled over
    seeds and time points (the authors' way); a doubtful paper_std is named in the note.
    """
    ref = paper_reference(table)
    metric = ref["metric"].iloc[0]
    if set(ours_numeric["metric"]) - {metric}:
        raise ConfigError(
            f"ours_numeric holds metric {sorted(set(ours_numeric['metric']))}, table {table!r} is {metric!r}"
        )
    key = ["target", "column", "_omega"]
    ref = ref.assign(_omega=ref["omega"].round(6).fillna(-1.0))
    ours = ours_numeric.assign(_omega=ours_numeric["omega"].astype(float).round(6).fillna(-1.0))
    extra = sorted(set(ours["_omega"]) - set(ref["_omega"]))
    if extra:
        raise ConfigError(f"ours_numeric has omega {extra}, which table {table!r} does not report")
    ours = ours[key + ["mean", "std", "pooled_std", "n_seeds", "steps", "n_sources", "source_tasks"]].rename(
        columns={"mean": "ours_mean", "std": "ours_std", "pooled_std": "ours_pooled_std"}
    )
    theirs = ref[key + ["mean", "std", "std_doubt"]].rename(
        columns={"mean": "paper_mean", "std": "paper_std", "std_doubt": "paper_std_doubt"}
    )
    merged = theirs.merge(ours, on=key, how="outer")
    merged = merged.assign(omega=merged["_omega"].where(merged["_omega"] >= 0))
    merged = merged.assign(note=merged.apply(_comparison_note, axis=1))
    merged = merged.assign(_t=merged["target"].map(target_rank), _b=merged["column"] == "Baseline")
    merged = merged.sort_values(["_t", "target", "_b", "_omega", "column"]).reset_index(drop=True)
    return merged[
        [
            "target",
            "omega",
            "column",
            "ours_mean",
            "ours_std",
            "ours_pooled_std",
            "n_seeds",
            "steps",
            "paper_mean",
            "paper_std",
            "note",
        ]
    ]
