"""Fixtures of the evaluation tests: three scripted episodes, and a scripted planner with constant critics."""

import numpy as np
import pytest

from pipeline.evaluation import runner
from tests.agents.agent_fakes import ScriptedPlanner, make_episode


class ConstantCritic:
    def p_feasible(self, texts):
        return np.full(len(texts), 0.9)

    def score(self, texts):
        return np.full(len(texts), 9.0)


@pytest.fixture
def fake_components(monkeypatch):
    monkeypatch.setattr(
        runner,
        "components",
        lambda spec: (
            ScriptedPlanner(),
            {
                "feasibility": ConstantCritic(),
                "quality": ConstantCritic(),
                "dgap": ConstantCritic(),
            },
        ),
    )


@pytest.fixture
def episodes(apartment1):
    return {"test": [make_episode(apartment1, episode_id=f"ep-{i}").to_row() for i in range(3)]}
