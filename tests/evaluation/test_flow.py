"""How the `tune` stage picks tau and beta from validation scores."""
from pipeline.evaluation.flow import best_setting


def test_sr_first_then_goal_progress_then_the_preferred_end():
    assert best_setting({5.0: (10.0, 20.0), 8.0: (20.0, 5.0)}, "low") == 8.0  # SR decides
    assert best_setting({5.0: (0.0, 20.0), 8.0: (0.0, 35.0)}, "low") == 8.0  # SR ties: goal progress decides
    assert best_setting({4.0: (0.0, 20.0), 6.0: (0.0, 20.0), 8.0: (0.0, 20.0)}, "low") == 4.0  # full tie: loosest
    assert best_setting({1.0: (5.0, 20.0), 4.0: (5.0, 20.0)}, "high") == 4.0


def test_the_tuned_cf_threshold_reaches_the_agents_spec():
    from pipeline.config import Params
    from pipeline.evaluation.flow import make_spec

    p = Params()
    assert make_spec(p, "m", {}, 5.0, 1.0).evaluation["feasibility_threshold"] == p.evaluation.feasibility_threshold
    assert make_spec(p, "m", {}, 5.0, 1.0, feasibility_threshold=0.7).evaluation["feasibility_threshold"] == 0.7


def test_cf_threshold_grid_values_must_be_probabilities():
    import pytest

    from pipeline.config import EvaluationParams

    with pytest.raises(ValueError, match="feasibility_threshold_grid"):
        EvaluationParams(feasibility_threshold_grid=[0.5, 1.5])
    with pytest.raises(ValueError, match="feasibility_threshold_grid"):
        EvaluationParams(feasibility_threshold_grid=[])
