"""How the `tune` stage picks tau and beta from validation scores."""
from pipeline.evaluation.flow import best_setting


def test_sr_first_then_goal_progress_then_the_preferred_end():
    assert best_setting({5.0: (10.0, 20.0), 8.0: (20.0, 5.0)}, "low") == 8.0  # SR decides
    assert best_setting({5.0: (0.0, 20.0), 8.0: (0.0, 35.0)}, "low") == 8.0  # SR ties: goal progress decides
    assert best_setting({4.0: (0.0, 20.0), 6.0: (0.0, 20.0), 8.0: (0.0, 20.0)}, "low") == 4.0  # full tie: loosest
    assert best_setting({1.0: (5.0, 20.0), 4.0: (5.0, 20.0)}, "high") == 4.0
