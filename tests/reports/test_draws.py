"""Two test draws compared cell by cell, unpaired."""

import pandas as pd
import pytest

from pipeline.reports.draws import compare_draws, markdown


def _table(path, cells: dict[str, tuple[int, int]], status: str = "run"):
    rows = []
    for method, (k, n) in cells.items():
        row = {"method": method, "status": status}
        for split in ("in_distribution", "pooled"):
            row[f"{split}_successes"], row[f"{split}_episodes"] = k, n
        rows.append(row)
    rows.append({"method": "progprompt", "status": "needs an LLM backend"})
    pd.DataFrame(rows).to_csv(path, index=False)


def test_a_cell_that_moved_between_draws_is_flagged_and_a_stable_one_is_not(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    _table(a / "table2.csv", {"ddcg": (17, 100), "lid": (6, 100)})
    _table(b / "table2.csv", {"ddcg": (45, 100), "lid": (7, 100), "mldt": (3, 100)})
    pairs = compare_draws(a, b, tables=("table2",))
    cells = {(c.method, c.split): c for c in pairs}
    assert set(cells) == {(m, s) for m in ("ddcg", "lid") for s in ("in_distribution", "pooled")}  # both draws only
    assert cells[("ddcg", "pooled")].p_holm < 0.05 and cells[("lid", "pooled")].p_holm == pytest.approx(1.0)
    assert (cells[("ddcg", "pooled")].k_a, cells[("ddcg", "pooled")].k_b) == (17, 45)
    text = markdown(pairs, "seed 1", "seed 2")
    assert "| table2 | ddcg | pooled | 17.0 (17/100) [10.9, 25.5] | 45.0 (45/100)" in text
    assert "after Holm: 2 of 4: ddcg in_distribution, ddcg pooled" in text
    _table(a / "table3.csv", {"ddcg": (17, 100), "ddcg_no_cq": (15, 100)})
    _table(b / "table3.csv", {"ddcg": (45, 100), "ddcg_no_cq": (14, 100)})
    both = compare_draws(a, b)
    assert [(c.table, c.method) for c in both].count(("table3", "ddcg")) == 0  # DDCG once, under Table 2
    assert len(both) == 6


def test_a_file_that_is_not_a_generated_table_is_named(tmp_path):
    (tmp_path / "table2.csv").write_text("x,y\n1,2\n")
    with pytest.raises(ValueError, match=r"table2.csv: not a generated table"):
        compare_draws(tmp_path, tmp_path, tables=("table2",))
