"""Two test draws side by side: the same methods, models and params on two independent samples of test
episodes (two `episodes.test_seed` values). The episodes differ, so a cell is compared unpaired (Fisher's
exact test on successes/episodes), Holm-corrected over all cells; a draw-to-draw difference that survives
Holm says the SR depends on the sample more than its interval admits."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pandas as pd
from scipy.stats import fisher_exact

from pipeline.reports.stats import holm, wilson
from pipeline.tasks.generator import TEST_SPLITS

SPLITS = (*TEST_SPLITS, "pooled")


@dataclass
class CellPair:
    table: str
    method: str
    split: str
    k_a: int
    n_a: int
    k_b: int
    n_b: int
    p: float
    p_holm: float = float("nan")


def _counts(path: Path) -> dict[tuple[str, str], tuple[int, int]]:
    df = pd.read_csv(path)
    missing = {"method", "status"} - set(df.columns)
    if missing:
        raise ValueError(f"{path}: not a generated table (no column {sorted(missing)})")
    out = {}
    for _, row in df[df["status"] == "run"].iterrows():
        for split in SPLITS:
            n = row.get(f"{split}_episodes")
            if pd.notna(n) and int(n) > 0:
                out[(row["method"], split)] = (int(row[f"{split}_successes"]), int(n))
    return out


def compare_draws(
    dir_a: str | Path, dir_b: str | Path, tables: tuple[str, ...] = ("table2", "table3")
) -> list[CellPair]:
    """Every (method, split) cell present in both draws' `<table>.csv`, with Fisher's p and Holm's; a method in
    several tables (DDCG heads Table 3 too) is compared once, under the first."""
    pairs, seen = [], set()
    for table in tables:
        a, b = _counts(Path(dir_a) / f"{table}.csv"), _counts(Path(dir_b) / f"{table}.csv")
        for key in [k for k in a if k in b and k not in seen]:
            seen.add(key)
            (ka, na), (kb, nb) = a[key], b[key]
            p = float(fisher_exact([[ka, na - ka], [kb, nb - kb]]).pvalue)
            pairs.append(CellPair(table, key[0], key[1], ka, na, kb, nb, p))
    for pair, ph in zip(pairs, holm([c.p for c in pairs])):
        pair.p_holm = ph
    return pairs


def _sr(k: int, n: int) -> str:
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.1f} ({k}/{n}) [{lo:.1f}, {hi:.1f}]"  # wilson is in percent


def markdown(pairs: list[CellPair], name_a: str, name_b: str) -> str:
    lines = [
        f"# Two test draws: {name_a} and {name_b}",
        "",
        "The same models and params on two independent samples of test episodes. Each cell is SR (successes/"
        "episodes) [Wilson 95% interval]; p is Fisher's exact test between the draws (unpaired: the episodes "
        f"differ), Holm over all {len(pairs)} cells.",
        "",
        f"| table | method | split | {name_a} | {name_b} | p | Holm |",
        "|---|---|---|---|---|---|---|",
    ]
    for c in pairs:
        lines.append(
            f"| {c.table} | {c.method} | {c.split} | {_sr(c.k_a, c.n_a)} | {_sr(c.k_b, c.n_b)} "
            f"| {c.p:.3f} | {c.p_holm:.3f} |"
        )
    significant = [c for c in pairs if c.p_holm < 0.05]
    lines += [
        "",
        f"Cells that differ between the draws after Holm: {len(significant)} of {len(pairs)}"
        + (": " + ", ".join(f"{c.method} {c.split}" for c in significant) if significant else "."),
        "",
    ]
    return "\n".join(lines)
