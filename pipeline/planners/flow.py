"""Prefect flow of the `train_planner` stage."""

from __future__ import annotations

from pathlib import Path

from prefect import flow

from pipeline.agents.visits import policy_success, visited_states
from pipeline.config import EvaluationParams, LocalPlannerParams
from pipeline.io import atomic_path, write_json
from pipeline.planners.dagger import train_with_dagger
from pipeline.planners.local import PromptFormat, demonstrations
from pipeline.tasks.splits import load_split


@flow(name="train-planner", log_prints=False, persist_result=False)
def train_planner_flow(
    params: LocalPlannerParams,
    evaluation: EvaluationParams,
    num_candidates: int,
    episodes_dir: str,
    out_dir: str,
    report_path: str,
) -> dict:
    fmt = PromptFormat.from_params(params)
    train_eps = load_split(Path(episodes_dir) / "train.parquet")
    val_eps = load_split(Path(episodes_dir) / "validation.parquet")
    train = demonstrations(train_eps, fmt, params.max_train_examples)
    val = demonstrations(val_eps, fmt, 400)
    # the last validation episodes score each round; `tune` uses the first evaluation.validation_episodes
    scoring = val_eps[-params.dagger.validation_episodes :]
    with atomic_path(out_dir) as tmp:
        meta = train_with_dagger(
            train,
            val,
            train_eps,
            scoring,
            params,
            evaluation.step_limit,
            num_candidates,
            tmp,
            visit=visited_states,
            score=policy_success,
        )
    write_json(meta, report_path)
    return meta
