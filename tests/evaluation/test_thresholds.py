"""Threshold grids from a critic's own score percentiles, and where a threshold cuts."""

import numpy as np
import pandas as pd
import pytest
from tests.agents.agent_fakes import (
    EXPERT,
    ScriptedPlanner,
    TableQuality,
    TruthFeasibility,
    ev_params,
    make_episode,
    short,
)

from pipeline.agents.registry import make_agent
from pipeline.agents.rollout import rollout
from pipeline.env import VirtualHomeEnv
from pipeline.evaluation.thresholds import NO_THRESHOLD, critic_grids, threshold_grid


def test_the_grid_is_no_threshold_and_the_scores_percentiles():
    scores = np.arange(1.0, 101.0) / 10  # 0.1 .. 10.0
    grid, named = threshold_grid(scores, [10, 25, 50])
    assert named == {"none": NO_THRESHOLD, **{f"p{p}": pytest.approx(np.percentile(scores, p)) for p in (10, 25, 50)}}
    assert grid == sorted(named.values()) and grid[0] == 0.0


def test_scores_are_clipped_as_the_agents_clip_them_and_equal_values_appear_once():
    grid, named = threshold_grid([-3.0, -1.0, 12.0, 15.0], [10, 25])
    assert named["p10"] == named["p25"] == 0.0 and grid == [0.0]
    with pytest.raises(ValueError, match="no scores"):
        threshold_grid([], [10])


def test_cq_percentiles_come_from_the_feasible_candidates_only():
    class ByNumber:
        def score(self, texts):
            return np.array([float(t) for t in texts])

    rows = pd.DataFrame({"text": ["1", "2", "3", "4", "9"], "feasible": [1, 1, 1, 1, 0]})
    grids = critic_grids({"quality": ByNumber(), "dgap": ByNumber()}, rows, [50])
    assert grids["tau"]["values"]["p50"] == 2.5 and grids["tau"]["candidates"] == 4
    assert grids["dgap_threshold"]["values"]["p50"] == 3.0 and grids["dgap_threshold"]["candidates"] == 5


@pytest.mark.parametrize("score,verdict", [(6.0, "chosen"), (np.nextafter(6.0, 0.0), "low_quality")])
def test_a_candidate_exactly_at_tau_passes_and_one_just_below_is_rejected(apartment1, score, verdict):
    env = VirtualHomeEnv()
    critics = {"feasibility": TruthFeasibility(env), "quality": TableQuality({short(EXPERT[0]): score}, default=1.0)}
    agent = make_agent(
        "ddcg", ScriptedPlanner(), critics, ev_params(candidate_budget=1), tau=6.0, beta=1.0, n_candidates=1
    )
    first = rollout(make_episode(apartment1), agent, max_steps=1, seed=0, env=env).step_records[0]
    assert first.proposals[0].verdict == verdict
