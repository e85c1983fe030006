"""Tables come from records: SR and both Exec definitions checked against hand-computed values."""

import pandas as pd
import pytest

from pipeline.reports.plots import plot_sr_by_method, plot_sr_vs_tau
from pipeline.reports.tables import failures_table, summarize, summary_frame, write_tables


def rec(eid, success, sent, executed, failures=None):
    return {
        "episode_id": eid,
        "success": success,
        "n_sent": sent,
        "n_executed": executed,
        "any_failure": executed < sent,
        "steps": sent,
        "planner_calls": sent + 1,
        "tokens_in": 0,
        "tokens_out": 0,
        "critic_calls": 2,
        "failures_by_error_type": failures or {},
        "wall_seconds": 0.5,
    }


# DDCG: a solved with no failed action, b failed with failed actions, c failed with none (ran out of steps): SR
# 1/3 and episode-level Exec 2/3 differ, and neither equals its inverse (2/3, 1/3), so a swapped or inverted count shows
RECORDS = {
    ("ddcg", "in_distribution"): [
        rec("a", True, 4, 4),
        rec("b", False, 6, 3, {"missing": 2, "afford": 1}),
        rec("c", False, 5, 5),
    ],
    ("lid", "in_distribution"): [rec("a", False, 10, 5, {"missing": 5})],
}


def test_summarize_hand_computed():
    s = summarize(RECORDS[("ddcg", "in_distribution")])
    assert s["sr"] == 100.0 * 1 / 3  # a solved; b, c not
    assert s["exec_step"] == 100.0 * 12 / 15  # executed / sent pooled over episodes: (4 + 3 + 5) / (4 + 6 + 5)
    assert s["exec_episode"] == 100.0 * 2 / 3  # a and c had no failed action, b had
    assert s["planner_calls"] == 6.0  # (5 + 7 + 6) / 3
    assert s["failures_by_error_type"] == {"afford": 1, "missing": 2}
    assert s["goal_progress"] is None  # records without goal counts (older runs)


def test_goal_progress_pools_goal_conditions():
    a = {**rec("a", True, 4, 4), "goal_progress": [2, 1], "goal_counts": [2, 1]}
    b = {**rec("b", False, 6, 3), "goal_progress": [1, 0, 0], "goal_counts": [2, 1, 1]}
    assert summarize([a, b])["goal_progress"] == 100.0 * 4 / 7


def test_tables_and_plots_written(tmp_path):
    summary = summary_frame(RECORDS)
    write_tables(RECORDS, "Ours: test provenance.", tmp_path)
    t2 = (tmp_path / "table2.md").read_text()
    assert "Ours: test provenance." in t2 and "re-creation" in t2
    # Exec 12/15 = 80.0. Wilson 1/3, z^2 = 3.8416: centre (1/3 + z^2/6) / (1 + z^2/3) = 0.97360 / 2.28053 = 0.42692,
    # half-width 1.96 * sqrt(2/27 + z^2/36) / 2.28053 = 1.96 * 0.42519 / 2.28053 = 0.36543 -> [6.1, 79.2]
    assert "| DDCG (paper: DDCG-GPT4) | 80.0 | 33.3 (1/3) [6.1, 79.2] | 95.0 | 94.1 |" in t2
    assert "opposite orders" in t2 and "opposite orders" in (tmp_path / "table3.md").read_text()  # the paper's mismatch
    csv = pd.read_csv(tmp_path / "table2.csv")
    assert csv.loc[csv.method == "lid", "in_distribution_sr"].item() == 0.0
    ddcg = csv.set_index("method").loc["ddcg"]
    assert (ddcg.in_distribution_sr, ddcg.in_distribution_exec_episode) == pytest.approx((100 / 3, 200 / 3))  # 1/3, 2/3
    assert (ddcg.in_distribution_successes, ddcg.in_distribution_episodes, ddcg.pooled_successes) == (1, 3, 1)
    assert failures_table(RECORDS).loc["lid", "missing"] == 5
    plot_sr_by_method(summary, tmp_path / "a.png")
    plot_sr_vs_tau(pd.DataFrame({"tau": [5, 7], "beta": [1, 1], "sr": [10, 20]}), tmp_path / "b.png")
    plot_sr_vs_tau(
        pd.DataFrame({"tau": [5, 7], "beta": [1, 1], "sr": [0, 0], "goal_progress": [20.0, 35.0]}), tmp_path / "c.png"
    )
    assert all((tmp_path / f).stat().st_size > 1000 for f in ("a.png", "b.png", "c.png"))


def test_table3_has_our_rows_with_no_paper_numbers(tmp_path):
    records = {
        **RECORDS,
        ("ddcg_oracle_cq", "in_distribution"): [rec("a", True, 4, 4), rec("b", False, 5, 5)],
        ("ddcg_oracle", "in_distribution"): [rec("a", True, 3, 3), rec("b", True, 4, 4)],
    }
    write_tables(records, "Ours: test provenance.", tmp_path)
    t3 = (tmp_path / "table3.md").read_text()
    assert "| DDCG, learned C_F + oracle C_Q (ours) | 100.0 | 50.0 (1/2) [9.5, 90.5] | - | - |" in t3
    assert "| DDCG, oracle critics (ours, an upper bound) | 100.0 | 100.0 (2/2) [34.2, 100.0] | - | - |" in t3
    csv = pd.read_csv(tmp_path / "table3.csv")
    assert list(csv.method) == [
        *("ddcg", "ddcg_no_cf", "ddcg_no_cq", "ddcg_no_sim"),
        *("ddcg_oracle", "ddcg_oracle_cf", "ddcg_oracle_cq"),
    ]
    assert csv.set_index("method").loc[["ddcg_oracle_cq", "ddcg_oracle"], "in_distribution_paper_sr"].isna().all()
