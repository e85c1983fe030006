"""Two test draws compared cell by cell, unpaired."""

import pandas as pd
import pytest

from pipeline.reports.draws import compare_draws, markdown


def _table(path, cells: dict[str, dict[str, tuple[int, int]]], status: str = "run"):
    """cells: method -> split -> (successes, episodes)."""
    rows = []
    for method, splits in cells.items():
        row = {"method": method, "status": status}
        for split, (k, n) in splits.items():
            row[f"{split}_successes"], row[f"{split}_episodes"] = k, n
        rows.append(row)
    rows.append({"method": "progprompt", "status": "needs an LLM backend"})
    pd.DataFrame(rows).to_csv(path, index=False)


def _cells(**by_method: tuple[tuple[int, int], tuple[int, int]]) -> dict[str, dict[str, tuple[int, int]]]:
    """method=((in_distribution k, n), (pooled k, n))."""
    return {m: {"in_distribution": i, "pooled": p} for m, (i, p) in by_method.items()}


def test_a_cell_that_moved_between_draws_is_flagged_and_a_stable_one_is_not(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    # each split has its own counts (pooled over 300 episodes, in-distribution over 100), so a cell read off the
    # other split's columns shows: DDCG moves on in-distribution (17 -> 45 of 100) but not pooled (50 -> 62 of 300)
    _table(a / "table2.csv", _cells(ddcg=((17, 100), (50, 300)), lid=((6, 100), (20, 300))))
    _table(b / "table2.csv", _cells(ddcg=((45, 100), (62, 300)), lid=((7, 100), (21, 300)), mldt=((3, 100), (9, 300))))
    pairs = compare_draws(a, b, tables=("table2",))
    cells = {(c.method, c.split): c for c in pairs}
    assert set(cells) == {(m, s) for m in ("ddcg", "lid") for s in ("in_distribution", "pooled")}  # both draws only
    got = {key: (c.k_a, c.n_a, c.k_b, c.n_b) for key, c in cells.items()}
    assert got == {
        ("ddcg", "in_distribution"): (17, 100, 45, 100),
        ("ddcg", "pooled"): (50, 300, 62, 300),
        ("lid", "in_distribution"): (6, 100, 7, 100),
        ("lid", "pooled"): (20, 300, 21, 300),
    }
    assert cells[("ddcg", "in_distribution")].p_holm < 0.05 and cells[("ddcg", "pooled")].p_holm > 0.05
    assert cells[("lid", "pooled")].p_holm == pytest.approx(1.0)
    text = markdown(pairs, "seed 1", "seed 2")
    # Wilson, z^2 = 3.8416, z^2/300 = 0.012805: 50/300 centre (1/6 + 0.006403) / 1.012805 = 0.17088, half-width
    # 1.96 * sqrt((1/6)(5/6)/300 + z^2/360000) / 1.012805 = 0.04212 -> [12.9, 21.3]; 62/300 likewise 0.21038 +- 0.04568
    assert "| table2 | ddcg | in_distribution | 17.0 (17/100) [10.9, 25.5] | 45.0 (45/100)" in text
    assert "| table2 | ddcg | pooled | 16.7 (50/300) [12.9, 21.3] | 20.7 (62/300) [16.5, 25.6] |" in text
    assert text.endswith("after Holm: 1 of 4: ddcg in_distribution\n")
    _table(a / "table3.csv", _cells(ddcg=((17, 100), (50, 300)), ddcg_no_cq=((15, 100), (40, 300))))
    _table(b / "table3.csv", _cells(ddcg=((45, 100), (62, 300)), ddcg_no_cq=((14, 100), (41, 300))))
    both = compare_draws(a, b)
    assert [(c.table, c.method) for c in both].count(("table3", "ddcg")) == 0  # DDCG once, under Table 2
    assert len(both) == 6


def test_a_file_that_is_not_a_generated_table_is_named(tmp_path):
    (tmp_path / "table2.csv").write_text("x,y\n1,2\n")
    with pytest.raises(ValueError, match=r"table2.csv: not a generated table"):
        compare_draws(tmp_path, tmp_path, tables=("table2",))
