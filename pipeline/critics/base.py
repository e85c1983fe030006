"""What agents need from a trained critic: batched scores for many candidate texts."""

from __future__ import annotations

from typing import Protocol

import numpy as np


class FeasibilityCritic(Protocol):
    def p_feasible(self, texts: list[str]) -> np.ndarray:
        """P(feasible) in [0, 1] per text (C_F(s, a) = 1 when above the threshold)."""
        ...


class QualityCritic(Protocol):
    def score(self, texts: list[str]) -> np.ndarray:
        """Quality score per text, on the 0-10 scale of the synthesized labels."""
        ...


# Where the DAG's train stages write each critic (their DVC outs), by the kind the agents and the scorer name.
CRITIC_DIRS = {"feasibility": "models/cf", "quality": "models/cq", "dgap": "models/dgap"}
PROGRESS_CQ_DIR = "models/cq_progress"  # C_Q trained on the progress labels (ddcg_cq_progress)
