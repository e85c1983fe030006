"""Held-out critic metrics beyond the metric modules: ranking within a state, means per kind, and splits scored
apart."""

import numpy as np
import pandas as pd
import pytest

from pipeline.critics.evaluation import evaluate_regressor, expert_top1, spearman_within_state, state_groups


def _rows():
    # two states: A (expert + 2 others), B (expert + 1 other); C has no expert row and is not ranked
    texts = [
        "A || action: e",
        "A || action: x",
        "A || action: w",
        "B || action: e",
        "B || action: y",
        "C || action: z",
    ]
    return pd.DataFrame(
        {
            "text": texts,
            "kind": ["expert", "suboptimal", "suboptimal", "expert", "suboptimal", "suboptimal"],
            "action": ["e", "x", "w", "e", "y", "z"],
            "score": [10.0, 5.0, 4.0, 10.0, 6.0, 3.0],
            "feasible": 1,
        }
    )


def test_expert_top1_counts_states_where_the_expert_row_scores_highest():
    df = _rows()
    assert expert_top1(df, np.array([9.0, 3.0, 2.0, 5.0, 7.0, 1.0])) == (0.5, 2)  # A right, B wrong
    assert expert_top1(df, np.array([9.0, 9.0, 2.0, 8.0, 7.0, 1.0])) == (0.5, 2)  # a tie counts against the expert


class _Fixed:
    def __init__(self, scores):
        self.scores = np.asarray(scores, dtype=float)

    def score(self, texts):
        return self.scores[: len(texts)]


def _states():
    """Rows of 6 states, interleaved (grouping must follow the state text, not the row order):
    A expert + 2, B expert + 1, C one row, D expert + 2 (the expert scored lowest), E constant labels, F expert
    + 2 with constant scores."""
    rows = [  # state, action, kind, label, score
        ("A", "e", "expert", 10.0, 9.0),
        ("B", "e", "expert", 10.0, 5.0),
        ("A", "x", "suboptimal", 5.0, 3.0),
        ("D", "d", "expert", 10.0, 1.0),
        ("C", "z", "suboptimal", 3.0, 4.0),
        ("A", "w", "suboptimal", 4.0, 2.0),
        ("E", "p", "suboptimal", 6.0, 1.0),
        ("B", "y", "suboptimal", 6.0, 7.0),
        ("D", "u", "suboptimal", 2.0, 2.0),
        ("E", "q", "suboptimal", 6.0, 2.0),
        ("F", "e", "expert", 10.0, 5.0),
        ("D", "v", "suboptimal", 7.0, 3.0),
        ("E", "r", "suboptimal", 6.0, 3.0),
        ("F", "s", "suboptimal", 8.0, 5.0),
        ("F", "t", "suboptimal", 3.0, 5.0),
    ]
    df = pd.DataFrame(
        {
            "text": [f"goal: g | room: {s} || action: {a}" for s, a, *_ in rows],
            "action": [a for _, a, *_ in rows],
            "kind": [k for _, _, k, *_ in rows],
            "score": [y for *_, y, _ in rows],
            "feasible": 1,
        }
    )
    return df, np.array([p for *_, p in rows])


def test_ranking_metrics_by_hand():
    df, scores = _states()
    res = evaluate_regressor(_Fixed(scores), df)
    # ranked: A (hit), B (7 > 5), D (expert 1 < 3), F (a tie) -> 1 of 4
    assert res["states_ranked"] == 4 and res["expert_top1"] == 0.25
    # >= 3 rows, non-constant labels: A rho 1, D labels (10, 2, 7) vs scores (1, 2, 3): rho -0.5, F constant
    # scores: 0; B (2 rows) and E (constant labels) left out
    assert res["states_spearman"] == 3 and np.isclose(res["spearman_within_state"], (1.0 - 0.5 + 0.0) / 3)
    assert res["mean_by_kind"] == {
        "expert": {"pred": 5.0, "label": 10.0, "n": 4},
        "suboptimal": {"pred": 37 / 11, "label": 56 / 11, "n": 11},
    }
    assert np.isclose(res["spearman"], pd.Series(df.score).corr(pd.Series(scores), method="spearman"))  # global


def test_within_state_spearman_needs_three_rows():
    df, scores = _states()
    assert spearman_within_state(df, scores, min_rows=2) == (pytest.approx((1.0 - 1.0 - 0.5 + 0.0) / 4), 4)  # B: -1


def test_state_groups_follow_the_text_before_the_candidate():
    df, _ = _states()
    groups = {df.text[i[0]].split(" || ")[0][-1]: list(i) for i in state_groups(df)}
    assert groups == {"A": [0, 2, 5], "B": [1, 7], "D": [3, 8, 11], "C": [4], "E": [6, 9, 12], "F": [10, 13, 14]}


def test_each_split_is_scored_alone(tmp_path_factory):
    """One report's splits match each split evaluated alone by a fresh, uncached scorer."""
    from pipeline.critics.evaluation import evaluate_critics
    from pipeline.critics.scorer import load_critic
    from tests.critics.critic_fakes import synthetic_frame, trained_critics

    t = trained_critics(tmp_path_factory)
    other = synthetic_frame(12, 7, "novel_tasks")
    report = evaluate_critics({"quality": t["cq"]}, {"validation": t["val"], "novel_tasks": other})
    for split, df in (("validation", t["val"]), ("novel_tasks", other)):
        alone = evaluate_regressor(load_critic(t["cq"], cache_size=0), df[df.feasible == 1])
        got = report["splits"][split]["cq"]
        assert got["n"] == alone["n"] and got["states_ranked"] == alone["states_ranked"]
        for key in ("mse", "spearman", "expert_top1", "spearman_within_state"):
            assert got[key] == pytest.approx(alone[key], abs=1e-6), (split, key)  # float32 batching noise
    assert report["splits"]["validation"]["cq"]["n"] != report["splits"]["novel_tasks"]["cq"]["n"]


def test_the_metrics_score_with_the_scorer_the_agents_load_and_fp32_beside_it(tmp_path_factory, monkeypatch):
    """evaluate_critics_flow loads each critic with `load_critic_from_params` and the evaluation's scoring params,
    as `runner.components` does for the agents; with int8 the fp32 metrics of validation are reported beside them."""
    from pipeline.critics import scorer
    from pipeline.critics.evaluation import evaluate_regressor
    from pipeline.critics.flow import evaluate_critics_flow
    from tests.critics.critic_fakes import trained_critics
    from tests.params_helpers import section
    from tests.prefect_harness import prefect_harness

    t = trained_critics(tmp_path_factory)
    data = tmp_path_factory.mktemp("critic_data")
    t["val"].to_parquet(data / "validation.parquet")
    t["val"].to_parquet(data / "novel_scenes.parquet")
    scoring = section("critics.scoring", quantize=True, cache_size=0)
    calls = []
    real = scorer.load_critic_from_params
    monkeypatch.setattr(scorer, "load_critic_from_params", lambda p, s: calls.append((str(p), s)) or real(p, s))
    dirs = {"feasibility": str(t["cf"]), "quality": str(t["cq"]), "dgap": str(t["dgap"])}
    with prefect_harness():
        report = evaluate_critics_flow(dirs, (str(data),), str(data / "metrics.json"), scoring)
    fp32_scoring = scoring.model_copy(update={"quantize": False})  # the fp32 metrics: params' scoring, unquantised
    assert sorted(p for p, s in calls if s == scoring) == sorted(dirs.values())
    assert sorted(p for p, s in calls if s == fp32_scoring) == sorted(dirs.values()) and len(calls) == 2 * len(dirs)
    feasible = t["val"][t["val"].feasible == 1]
    online = evaluate_regressor(real(t["cq"], scoring), feasible)
    fp32 = evaluate_regressor(scorer.load_critic(t["cq"], cache_size=0), feasible)
    assert report["splits"]["validation"]["cq"]["mse"] == pytest.approx(online["mse"], abs=1e-6)
    assert report["fp32"]["splits"]["validation"]["cq"]["mse"] == pytest.approx(fp32["mse"], abs=1e-6)
    assert report["scorer"]["quantize"] is True
    # every split as online; fp32 on validation only, where int8 was chosen
    assert set(report["splits"]) == {"validation", "novel_scenes"} and set(report["fp32"]["splits"]) == {"validation"}
