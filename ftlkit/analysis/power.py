"""How many seeds a comparison needs: the power of the test the tables use (paired.py), by simulation.

An analytic formula for a t-test overstates the power of an exact test at small n (the exact sign-flip
test cannot give p below 2 / 2^n, whatever the effect), so the power at n seeds is simulated with the
test itself: `simulations` draws of n normal per-seed differences (paired) or of n runs a side
(unpaired), with the observed mean and sd, each tested at level alpha / family. That is Holm's first
step, the strictest: the seeds it names are enough under Holm's correction of the table's family.

    power_at(...)            the simulated power at each n of a list
    seeds_needed(...)        the fewest seeds (up to MAX_SEEDS) that reach the target power
    study_power(comparisons) per comparison of a rendered report (tables/comparisons.csv)
    paper_power()            per comparison of the paper's tables (paper_results.csv, 3 seeds)
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from ftlkit import paper
from ftlkit.analysis.conditions import condition_label
from ftlkit.analysis.paired import (
    ALPHA,
    EXACT_PATTERNS,
    PAIRED,
    permutation_floor,
    permutation_p,
    sign_flip_floor,
    sign_flip_p,
)
from ftlkit.analysis.transfer_metrics import OMEGA0
from ftlkit.errors import ConfigError

POWER = 0.8  # the power a comparison should have
MAX_SEEDS = 500  # the most seeds seeds_needed looks at
SIMULATIONS = 1000  # draws per n (the power's simulation error is about 0.013 at 0.8)
POWER_COLUMNS = [
    "target",
    "label",
    "against",
    "metric",
    "test",
    "n",
    "difference",
    "sd",
    "sd_against",
    "effect",
    "within_one_std",
    "family",
    "level",
    "power",
    "seeds_needed",
]


def _check(power: float, alpha: float, simulations: int) -> None:
    if not 0 < power < 1:
        raise ConfigError(f"power must be in (0, 1), got {power}")
    if not 0 < alpha < 1:
        raise ConfigError(f"alpha must be in (0, 1), got {alpha}")
    if simulations < 10:
        raise ConfigError(f"simulations must be >= 10, got {simulations}")


def power_at(
    ns,
    difference: float,
    sd: float,
    level: float,
    paired: bool = True,
    sd_against: float | None = None,
    simulations: int = SIMULATIONS,
    seed: int = 0,
) -> np.ndarray:
    """Simulated power of the test at each n of ns: paired, n differences ~ N(difference, sd); unpaired, n runs a
    side ~ N(difference, sd) against N(0, sd_against). The same seeded draws serve every n (their first n)."""
    ns = [int(n) for n in ns]
    rng = np.random.default_rng(seed)
    z = rng.standard_normal((simulations, max(ns)))
    z_against = None if paired else rng.standard_normal((simulations, max(ns)))
    powers = []
    for n in ns:
        if paired:
            p = sign_flip_p(difference + sd * z[:, :n])
        else:
            assert sd_against is not None and z_against is not None  # unpaired: both sides' spread
            p = permutation_p(difference + sd * z[:, :n], sd_against * z_against[:, :n])
        powers.append(float((p <= level).mean()))
    return np.array(powers)


def _floor(n: int, paired: bool) -> float:
    return sign_flip_floor(n) if paired else permutation_floor(n, n)


def seeds_needed(
    difference: float,
    sd: float,
    level: float,
    paired: bool = True,
    sd_against: float | None = None,
    power: float = POWER,
    simulations: int = SIMULATIONS,
    seed: int = 0,
) -> int | None:
    """The fewest seeds (n a side) whose simulated power at `level` reaches `power`; None if more than MAX_SEEDS
    (or if there is no difference to detect). Every n is tried while the test is exact; above, the search
    doubles n, then bisects (power grows with n)."""
    if (
        difference == 0
        or not np.isfinite(difference)
        or not (sd >= 0)
        or (not paired and not (sd_against is not None and sd_against >= 0))
    ):
        return None

    def reaches(n: int) -> bool:
        return bool(power_at([n], difference, sd, level, paired, sd_against, simulations, seed)[0] >= power)

    exact = [n for n in range(2, MAX_SEEDS + 1) if (2**n if paired else math.comb(2 * n, n)) <= EXACT_PATTERNS]
    for n in exact:
        if _floor(n, paired) <= level and reaches(n):
            return n
    low, high = exact[-1], exact[-1] + 1
    while not reaches(high):
        if high >= MAX_SEEDS:
            return None
        low, high = high, min(2 * high, MAX_SEEDS)
    while high - low > 1:  # reaches(high), not reaches(low)
        middle = (low + high) // 2
        low, high = (low, middle) if reaches(middle) else (middle, high)
    return high


def _power_row(row: dict, paired: bool, alpha: float, power: float, simulations: int, seed: int) -> dict:
    """A comparison's effect, its power at its own n and the seeds it needs."""
    level = alpha / row["family"]
    difference, sd, sd_against = row["difference"], row["sd"], row["sd_against"]
    spread = sd if paired else math.sqrt(sd**2 + sd_against**2)
    if not np.isfinite(spread):  # one run: no spread to simulate
        effect = math.nan
    else:
        effect = difference / spread if spread > 0 else math.copysign(math.inf, difference) if difference else 0.0
    n = int(row["n"])
    at_n = (
        power_at([n], difference, sd, level, paired, sd_against, simulations, seed)[0]
        if n >= 2 and np.isfinite(difference) and np.isfinite(spread)
        else math.nan
    )
    needed = (
        seeds_needed(difference, sd, level, paired, sd_against, power, simulations, seed)
        if np.isfinite(difference) and np.isfinite(spread)
        else None
    )
    return {
        **row,
        "effect": effect,
        "level": level,
        "power": at_n,
        "seeds_needed": math.nan if needed is None else needed,
    }


def study_power(
    comparisons: pd.DataFrame, alpha: float = ALPHA, power: float = POWER, simulations: int = SIMULATIONS, seed: int = 0
) -> pd.DataFrame:
    """Per comparison of a rendered report (tables/comparisons.csv, paired.compare's columns): the observed
    difference and its spread (the paired differences' sd; unpaired, each side's sd), the effect (difference over
    that spread), the power at the seeds it used and the seeds it needs (POWER_COLUMNS)."""
    _check(power, alpha, simulations)
    rows = []
    for record in comparisons.to_dict("records"):
        paired = record["test"].startswith(PAIRED)
        sd = record["difference_sd"] if paired else record["sd"]
        row = {c: record[c] for c in ("target", "label", "against", "metric", "test", "n", "difference", "family")}
        row.update(
            sd=sd,
            sd_against=math.nan if paired else record["sd_against"],
            within_one_std=abs(record["difference"]) <= max(record["sd"], record["sd_against"]),
        )
        rows.append(_power_row(row, paired, alpha, power, simulations, seed))
    return pd.DataFrame(rows, columns=POWER_COLUMNS)


# The paper's comparisons: per target, metric and source count, omega 0.2 and 0.0 against the baseline and
# omega 0.2 against 0.0; a family is one target's comparisons of both metrics (18), as in our tables
# (transfer_metrics.FAMILIES: the outcomes together).
PAPER_COMPARISONS = ((paper.HEADLINE_OMEGA, "baseline"), (0.0, "baseline"), (paper.HEADLINE_OMEGA, OMEGA0))


def paper_power(
    alpha: float = ALPHA, power: float = POWER, simulations: int = SIMULATIONS, seed: int = 0
) -> pd.DataFrame:
    """Per comparison of the paper's omega tables (paper_results.csv, `paper.SEEDS` seeds a condition): the
    difference of the means, the spread of a paired difference taken as sqrt(std_a^2 + std_b^2) (the paper
    gives no pairing, so none is credited), its power at the paper's seeds and the seeds the paired sign-flip
    test needs (POWER_COLUMNS). The paper's std is pooled over seeds and time points (the authors' script)."""
    _check(power, alpha, simulations)
    ref = pd.read_csv(paper.RESULTS, dtype={"sources": str})
    rows = []
    for target in paper.TARGETS:
        family = []
        for metric in ("overall", "final"):
            cells = ref[(ref["target"] == target) & (ref["metric"] == metric) & ref["table"].str.contains("omega")]
            base = cells[(cells["sources"] == "baseline")].iloc[0]
            for n_sources in paper.SOURCE_COUNTS:
                for omega, against in PAPER_COMPARISONS:
                    a = _paper_cell(cells, n_sources, omega)
                    b = base if against == "baseline" else _paper_cell(cells, n_sources, 0.0)
                    family.append(
                        {
                            "target": target,
                            "label": condition_label("transfer", omega, n_sources),
                            "against": against,
                            "metric": metric,
                            "test": PAIRED,
                            "n": paper.SEEDS,
                            "difference": a["mean"] - b["mean"],
                            "sd": math.hypot(a["std"], b["std"]),
                            "sd_against": math.nan,
                            "within_one_std": abs(a["mean"] - b["mean"]) <= max(a["std"], b["std"]),
                        }
                    )
        rows += [_power_row({**row, "family": len(family)}, True, alpha, power, simulations, seed) for row in family]
    return pd.DataFrame(rows, columns=POWER_COLUMNS)


def _paper_cell(cells: pd.DataFrame, n_sources: int, omega: float) -> pd.Series:
    match = cells[(cells["sources"] == str(n_sources)) & np.isclose(cells["omega"].astype(float), omega)]
    return match.iloc[0]


def power_report(table: pd.DataFrame, seeds_used: str) -> str:
    """A power table (study_power, paper_power) as a Markdown table, with a summary line under it."""
    head = [
        "target",
        "condition",
        "against",
        "metric",
        "seeds",
        "difference",
        "sd",
        "effect",
        "level",
        f"power at {seeds_used}",
        f"seeds for {POWER:g}",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in table.to_dict("records"):
        needed = (
            "no difference"
            if row["difference"] == 0
            else "no spread (1 seed)"
            if pd.isna(row["effect"])
            else f"> {MAX_SEEDS}"
            if pd.isna(row["seeds_needed"])
            else str(int(row["seeds_needed"]))
        )
        sd = ", ".join(f"{v:.0f}" for v in (row["sd"], row["sd_against"]) if not pd.isna(v))
        cells = [
            row["target"],
            row["label"],
            row["against"],
            row["metric"],
            str(int(row["n"])),
            f"{row['difference']:.0f}",
            sd,
            f"{row['effect']:.2f}",
            f"{row['level']:.4f}",
            "" if pd.isna(row["power"]) else f"{row['power']:.2f}",
            needed,
        ]
        lines.append("| " + " | ".join(cells) + " |")
    needed = table["seeds_needed"]
    within = int(table["within_one_std"].sum())
    lines.append(
        f"\n{within} of {len(table)} differences are within one std (the larger of the two conditions'); "
        f"{int(needed.notna().sum())} can reach power {POWER:g} with up to {MAX_SEEDS} seeds"
        + (f" (median {needed.median():.0f}, fewest {needed.min():.0f})" if needed.notna().any() else "")
        + f"; {int((table['power'] >= POWER).sum())} have it at {seeds_used}."
    )
    return "\n".join(lines)
