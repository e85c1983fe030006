"""scripts/eq3_ranking.py: Eq. 3's order between C_Q's alone (beta 0) and the planner's (beta inf)."""

import importlib.util
import math
from pathlib import Path

import pytest

spec = importlib.util.spec_from_file_location(
    "eq3_ranking", Path(__file__).resolve().parents[1] / "scripts" / "eq3_ranking.py"
)
eq3 = importlib.util.module_from_spec(spec)
spec.loader.exec_module(eq3)

# the expert's action E: C_Q ranks it first, the planner second
SCORED = {"E": (9.0, -2.0), "P": (5.0, -0.5), "Q": (6.0, -3.0)}


@pytest.mark.parametrize(
    "beta, first",
    [(0.0, True), (1.0, True), (2.0, True), (4.0, False), (math.inf, False)],  # E over P iff 4 / beta > 1.5
)
def test_eq3_weights_cq_by_one_over_beta(beta, first):
    assert eq3.eq3_first(SCORED, "E", beta) is first


def test_a_tie_counts_against_the_expert():
    assert eq3.eq3_first({"E": (7.0, -1.0), "X": (7.0, -1.0)}, "E", 1.0) is False
    assert eq3.eq3_first({"E": (7.0, -1.0), "X": (7.0, -2.0)}, "E", 0.0) is True  # C_Q's tie broken by log pi


def test_only_considered_candidates_with_a_score_count():
    step = {
        "proposals": [
            {"action": "E", "quality": 9.0, "logprob": -1.0, "verdict": "chosen"},
            {"action": "E", "quality": 1.0, "logprob": -9.0, "verdict": "repeat"},  # a second record of E
            {"action": "F", "quality": None, "logprob": -0.1, "verdict": "infeasible"},  # C_F rejected: no score
            {"action": "G", "quality": 3.0, "logprob": -0.2, "verdict": "over_budget"},  # never considered
        ]
    }
    assert eq3.scored_candidates(step) == {"E": (9.0, -1.0)}
