"""A critic's identity, in one place (`CRITICS`), and what agents need from a trained critic: batched scores.

Every consumer reads `CRITICS`: the training stage (stages/train_critic.py, one `train_critic@<short>` stage per
entry in dvc.yaml's foreach), the model's loss (`pipeline.critics.network`), its rows and label scaling
(`pipeline.critics.training`), the scorer (`pipeline.critics.scorer`), the held-out metrics
(`pipeline.critics.evaluation`), the stages that load the critics (tune, evaluate, evaluate_critics) and the
agents (`pipeline.agents.registry`).
tests/critics/test_registry.py checks that dvc.yaml and these consumers agree with it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np


class FeasibilityCritic(Protocol):
    def p_feasible(self, texts: list[str]) -> np.ndarray:
        """P(feasible) in [0, 1] per text (C_F(s, a) = 1 when above the threshold)."""
        ...


class QualityCritic(Protocol):
    def score(self, texts: list[str]) -> np.ndarray:
        """Quality score per text, on the 0-10 scale of the synthesized labels."""
        ...


@dataclass(frozen=True)
class CriticSpec:
    """One trained critic. `name` keys it in `critics` dicts, params and the agents; `kind` is what its model
    learns (stored as critic_meta.json's "kind"): critics of one kind share label column, loss, rows, output and
    scaling."""

    name: str
    kind: str
    short: str  # models/<short>, stage train_critic@<short>, reports/critic_<short>_train.json, metrics entry
    label_column: str  # the critic-data column its labels come from
    rows: Literal["all", "feasible"]  # the rows it trains and is evaluated on
    loss: Literal["bce", "mse"]
    output: Literal["p_feasible", "score"]  # its scorer's method (FeasibilityCritic, QualityCritic)
    scorer: str  # its class in pipeline.critics.scorer
    label_center: float  # regression targets are (label - center) / scale; scores are scaled back
    label_scale: float
    params: str  # the section of params.yaml's `critics` it trains with
    agents: tuple[str, ...]  # the methods of pipeline.agents.registry that need it
    tune: bool  # the tune stage loads it (its thresholds are chosen on validation)
    aliases: tuple[str, ...] = ()  # other keys under which make_agent finds it in `critics`

    @property
    def model_dir(self) -> str:
        return f"models/{self.short}"

    @property
    def stage(self) -> str:
        return f"train_critic@{self.short}"  # dvc.yaml's foreach names its stages <group>@<key>

    @property
    def train_report(self) -> str:
        return f"reports/critic_{self.short}_train.json"

    @property
    def curves_dir(self) -> str:
        return f"reports/training/{self.short}"  # dvclive's files, the stage's plots


CRITICS: dict[str, CriticSpec] = {
    s.name: s
    for s in (
        CriticSpec(
            name="feasibility",
            kind="feasibility",
            short="cf",
            label_column="feasible",
            rows="all",
            loss="bce",
            output="p_feasible",
            scorer="FeasibilityScorer",
            label_center=0.0,
            label_scale=1.0,
            params="feasibility",
            agents=("ddcg", "ddcg_no_cq", "ddcg_no_sim", "ddcg_oracle_cq"),
            tune=True,
            aliases=("cf", "c_f"),
        ),
        CriticSpec(
            name="quality",
            kind="quality",
            short="cq",
            label_column="score",
            rows="feasible",  # expert 10, suboptimal 3-9
            loss="mse",
            output="score",
            scorer="QualityScorer",
            label_center=6.5,
            label_scale=3.5,
            params="quality",
            agents=("ddcg", "ddcg_no_cf", "ddcg_no_sim", "ddcg_oracle_cf"),
            tune=True,
            aliases=("cq", "c_q"),
        ),
        CriticSpec(
            name="dgap",
            kind="dgap",
            short="dgap",
            label_column="score",
            rows="all",  # feasibility and quality in one 0-10 score
            loss="mse",
            output="score",
            scorer="QualityScorer",
            label_center=5.0,
            label_scale=5.0,
            params="dgap",
            agents=("dgap",),
            tune=True,
        ),
    )
}


def kinds() -> tuple[str, ...]:
    """The kinds a model can learn; each is the kind of the entry of CRITICS named after it."""
    return tuple(dict.fromkeys(s.kind for s in CRITICS.values()))


def kind_spec(kind: str) -> CriticSpec:
    """The entry that defines what a model of `kind` learns (its loss, rows, output, scaling, label column)."""
    if kind not in kinds():
        raise ValueError(f"unknown critic kind {kind!r}; expected one of {kinds()}")
    return CRITICS[kind]


def critic_dirs(names=None, *, tune: bool | None = None) -> dict[str, str]:
    """{name: model dir} (the train stages' outs) of the critics `names` (default all); with tune=True those the
    tune stage loads."""
    return {
        n: s.model_dir for n, s in CRITICS.items() if (names is None or n in names) and (tune is None or s.tune == tune)
    }


def reads(method: str) -> tuple[str, ...]:
    """The critics an agent method needs, by name."""
    return tuple(n for n, s in CRITICS.items() if method in s.agents)
