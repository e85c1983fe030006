"""The `report` flow on small hand-written record files: SR cells, paired tests and metrics computed by hand.

Episodes per split: e0..e9 (In-Distribution), s0..s9 (Novel Scenes), t0..t9 (Novel Tasks).
DDCG solves e0-e5, s0-s2, t0 (6/10, 3/10, 1/10; pooled 10/30).
LID solves nothing of those, plus an extra In-Distribution episode x that DDCG did not run (1/11, 0/10, 0/10):
  discordant b:c = 6:0, 3:0, 1:0, pooled 10:0 -> exact p 2/2^6 = 0.03125, 2/2^3 = 0.25, 1.0, 2/2^10 = 0.001953.
Inner Monologue solves e0-e4 and e6, s0-s2, t0-t2:
  b:c = 1:1, 0:0, 0:2, pooled 1:3 -> p 1.0, 1.0, 0.5, 2 * 5/16 = 0.625.
Table 2's Holm family is these 8; sorted 0.001953 x 8 = 0.015625, 0.03125 x 7 = 0.21875, the rest reach 1.
So only LID pooled is significant; LID In-Distribution (raw 0.03125) is not, after Holm.
ProgPrompt has a reason for having no records; MLDT, Tree-Planner and DGAP have no records at all.
Table 3: w/o C_F solves exactly what DDCG solves (4 comparisons, b = c = 0, p = 1); w/o C_Q ran In-Distribution
only and solves nothing there (b:c = 6:0 on it and pooled, p 0.03125 each). Family of 6: Holm 0.03125 x 6 = 0.1875
for both, so nothing is significant although both raw p are below 0.05.
"""

import json

import pandas as pd
import pytest

from pipeline.records import records_path, write_records
from pipeline.reports.flow import report_flow

SPLIT_IDS = {"in_distribution": "e", "novel_scenes": "s", "novel_tasks": "t"}


def rec(eid, success):
    return {
        "episode_id": eid,
        "success": success,
        "n_sent": 4,
        "n_executed": 4,
        "any_failure": False,
        "steps": 4,
        "planner_calls": 5,
        "tokens_in": 0,
        "tokens_out": 0,
        "critic_calls": 2,
        "failures_by_error_type": {},
        "wall_seconds": 0.5,
    }


def split_records(split, solved, extra=()):
    p = SPLIT_IDS[split]
    recs = [rec(f"{p}{i}", f"{p}{i}" in solved) for i in range(10)]
    return recs + [rec(e, True) for e in extra]


def solved(spec: str) -> set[str]:
    return set(spec.split()) if spec else set()


DDCG = {"in_distribution": "e0 e1 e2 e3 e4 e5", "novel_scenes": "s0 s1 s2", "novel_tasks": "t0"}
IM = {"in_distribution": "e0 e1 e2 e3 e4 e6", "novel_scenes": "s0 s1 s2", "novel_tasks": "t0 t1 t2"}


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    root = tmp_path_factory.mktemp("report")
    main, abl, out = root / "main", root / "ablations", root / "reports"

    def put(d, method, split, recs):
        path = records_path(d, method, split)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_records(path, list(reversed(recs)))  # order must not matter: pairs are by episode id

    for s in SPLIT_IDS:
        put(main, "ddcg", s, split_records(s, solved(DDCG[s])))
        put(main, "lid", s, split_records(s, set(), extra=("x",) if s == "in_distribution" else ()))
        put(main, "inner_monologue", s, split_records(s, solved(IM[s])))
        put(abl, "ddcg_no_cf", s, split_records(s, solved(DDCG[s])))
    put(abl, "ddcg_no_cq", "in_distribution", split_records("in_distribution", set()))
    (root / "tuning.json").write_text(json.dumps({"tau": 7.0, "curve": []}))
    pd.DataFrame({"tau": [5, 7], "beta": [1, 1], "sr": [10, 20]}).to_csv(root / "curve.csv", index=False)
    report_flow.fn(
        [str(main), str(abl)],
        "Ours: test.",
        str(root / "tuning.json"),
        str(root / "curve.csv"),
        str(out),
        reasons={"progprompt": "needs an LLM backend: open-loop programs end early"},
    )
    return out


def row(md: str, name: str, paired: bool = False) -> list[str]:
    """A row of the SR table, or with `paired` of the table of paired tests below it."""
    lines = md.splitlines()
    if paired:
        lines = lines[next(i for i, line in enumerate(lines) if line.startswith("| vs DDCG |")) :]
    line = next(line for line in lines if line.startswith(f"| {name} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def sentence(md: str) -> str:
    """The line under the paired tests that names the significant differences."""
    return next(line for line in md.splitlines() if line.startswith(("Significant at", "No difference", "No paired")))


def test_table2_sr_cells(reported):
    t2 = (reported / "table2.md").read_text()
    # Wilson 6/10 [31.27, 83.18], 3/10: centre (0.3 + 0.19207) / 1.38415 = 0.35552, half-width
    # 1.96 * sqrt(0.021 + 0.0096) / 1.38415 = 0.24772 -> [10.78, 60.32]; 1/10: [1.79, 40.41];
    # pooled 10/30: centre 0.35225, half-width 0.15995 -> [19.23, 51.22]
    assert row(t2, "DDCG (paper: DDCG-GPT4)") == [
        "DDCG (paper: DDCG-GPT4)",
        "100.0",
        "60.0 (6/10) [31.3, 83.2]",
        "95.0",
        "94.1",
        "100.0",
        "30.0 (3/10) [10.8, 60.3]",
        "73.6",
        "75.6",
        "100.0",
        "10.0 (1/10) [1.8, 40.4]",
        "83.3",
        "81.8",
        "33.3 (10/30) [19.2, 51.2]",
    ]
    # 1/11: centre (0.09091 + 0.17461) / 1.34922 = 0.19680, half-width 1.96 * sqrt(0.00751 + 0.00794) / 1.34922
    # = 0.18056 -> [1.62, 37.74]; 0/10: [0, 27.75]
    lid = row(t2, "LM policy alone (ours: LID without its action check)")
    assert lid[2] == "9.1 (1/11) [1.6, 37.7]" and lid[6] == "0.0 (0/10) [0.0, 27.8]"
    assert lid[-1] == "3.2 (1/31) [0.6, 16.2]"  # 1/31: centre 0.08383, half-width 0.07811
    checked = row(t2, "LID (LM policy, its action check) (paper: LID-ADG)")  # the paper's LID-ADG row is here
    assert checked[2] == "not run" and checked[3:5] == ["-", "46.7"] and checked[11:13] == ["-", "25.5"]
    assert lid[3:5] == ["-", "-"]
    pp = row(t2, "ProgPrompt")
    assert pp[1:3] == ["needs an LLM backend", "needs an LLM backend"] and pp[3:5] == ["87.3", "82.3"]
    assert row(t2, "MLDT")[2] == "not run" and row(t2, "DGAP (paper: DGAP-GPT4)")[-1] == "not run"


def test_table2_paired_tests_and_sentence(reported):
    t2 = (reported / "table2.md").read_text()
    assert row(t2, "LM policy alone (ours: LID without its action check)", paired=True) == [
        "LM policy alone (ours: LID without its action check)",
        "6:0 of 10, p 0.031, Holm 0.219",
        "3:0 of 10, p 0.250, Holm 1.000",
        "1:0 of 10, p 1.000, Holm 1.000",
        "10:0 of 30, p 0.002, Holm 0.016",
    ]
    assert row(t2, "Inner Monologue", paired=True)[1:] == [
        "1:1 of 10, p 1.000, Holm 1.000",
        "0:0 of 10, p 1.000, Holm 1.000",
        "0:2 of 10, p 0.500, Holm 1.000",
        "1:3 of 30, p 0.625, Holm 1.000",
    ]
    assert row(t2, "ProgPrompt", paired=True)[1:] == ["needs an LLM backend"] * 4
    assert t2.strip().splitlines()[-1] == "ProgPrompt: needs an LLM backend: open-loop programs end early."
    assert sentence(t2) == (
        "Significant at 0.05 after Holm's correction over this table's 8 comparisons: DDCG above "
        "LM policy alone (ours: LID without its action check) pooled over the three test splits "
        "(10:0 discordant episodes, Holm p 0.016). "
        "Every other difference is a tie at this sample size."
    )


def test_table3_ties_after_holm(reported):
    t3 = (reported / "table3.md").read_text()
    assert row(t3, "w/o C_Q", paired=True)[1:] == [
        "6:0 of 10, p 0.031, Holm 0.188",
        "-",
        "-",
        "6:0 of 10, p 0.031, Holm 0.188",
    ]
    assert row(t3, "w/o C_F", paired=True)[1] == "0:0 of 10, p 1.000, Holm 1.000"
    assert row(t3, "w/o simulator feedback (ours, not in the paper)")[2] == "not run"
    assert sentence(t3) == (
        "No difference is significant at 0.05 after Holm's correction over this table's 6 comparisons: "
        "all differences are ties at this sample size."
    )


def test_eval_metrics_carry_counts_intervals_and_p(reported):
    m = json.loads((reported / "eval_metrics.json").read_text())
    d = m["ddcg/in_distribution"]
    assert (d["successes"], d["episodes"], d["sr"]) == (6, 10, 60.0)
    assert d["sr_ci_low"] == pytest.approx(31.27, abs=0.01) and d["sr_ci_high"] == pytest.approx(83.18, abs=0.01)
    pooled = m["ddcg/pooled"]
    assert (pooled["successes"], pooled["episodes"]) == (10, 30)
    assert pooled["sr_ci_low"] == pytest.approx(19.23, abs=0.01)
    lid = m["paired_vs_ddcg"]["table2"]
    assert lid["lid/pooled"] == {"pairs": 30, "ref_only": 10, "other_only": 0, "p": 0.001953, "p_holm": 0.015625}
    assert lid["lid/in_distribution"]["p"] == 0.03125 and lid["lid/in_distribution"]["p_holm"] == 0.21875
    assert lid["inner_monologue/novel_tasks"]["other_only"] == 2
    assert len(lid) == 8 and len(m["paired_vs_ddcg"]["table3"]) == 6
    assert "progprompt/in_distribution" not in m


def test_table_csv_and_plot(reported):
    t2 = pd.read_csv(reported / "table2.csv").set_index("method")
    assert t2.loc["lid", "pooled_p_holm_vs_ddcg"] == pytest.approx(0.015625)
    assert (
        t2.loc["progprompt", "status"] == "needs an LLM backend: open-loop programs end early"
        and t2.loc["ddcg", "status"] == "run"
    )
    assert (reported / "plots" / "sr_by_method.png").stat().st_size > 1000
    plot = pd.read_csv(reported / "plots" / "sr_by_method.csv")
    assert {"sr_ci_low", "sr_ci_high"} <= set(plot.columns)


def test_no_records_at_all_does_not_crash(tmp_path):
    (tmp_path / "tuning.json").write_text("{}")
    pd.DataFrame({"tau": [5], "beta": [1], "sr": [0]}).to_csv(tmp_path / "curve.csv", index=False)
    report_flow.fn(
        [str(tmp_path / "none")], "Ours.", str(tmp_path / "tuning.json"), str(tmp_path / "curve.csv"), str(tmp_path)
    )
    t2 = (tmp_path / "table2.md").read_text()
    assert row(t2, "DDCG (paper: DDCG-GPT4)")[2] == "not run"
    assert sentence(t2).startswith("No paired comparison")
