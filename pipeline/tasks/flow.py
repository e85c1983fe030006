"""The build_episodes and build_test_episodes stages as Prefect flows: apartments -> held-out choices ->
train and validation (from `episodes.seed`), or the three test splits (from `episodes.test_seed`, relative
to the built train split) -> write, check on the written files, publish -> metrics.

The split files are written into a temporary directory beside `out_dir`, checked there
(`check_splits`, which also replays every expert plan in the simulator), and only then moved
into place in one step, so `out_dir` is either the complete new build or untouched.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd
from prefect import flow, task
from prefect.cache_policies import NO_CACHE

from pipeline.config import EpisodesParams
from pipeline.env.environment import VirtualHomeEnv
from pipeline.io import atomic_path, write_json
from pipeline.tasks.episode import Episode
from pipeline.tasks.expert import shortest_plan_length
from pipeline.tasks.generator import SPLITS
from pipeline.tasks.splits import (
    HeldOut,
    SplitBuilder,
    check_splits,
    choose_held_out,
    config_key,
    generate_split,
    load_apartments,
    load_splits,
)


def _stats(values: list[int | float]) -> dict:
    if not values:
        return {"n": 0}
    a = np.asarray(values, dtype=float)
    return {
        "n": int(a.size),
        "mean": round(float(a.mean()), 3),
        "std": round(float(a.std()), 3),
        "min": float(a.min()),
        **{f"p{q}": round(float(np.percentile(a, q)), 3) for q in (10, 25, 50, 75, 90)},
        "max": float(a.max()),
    }


def generate_all_splits(
    params: EpisodesParams, builder: SplitBuilder, generate=generate_split
) -> dict[str, list[Episode]]:
    """Train first (the other splits are defined relative to it), then validation; disjoint by construction."""
    env, taken, out = VirtualHomeEnv(), set(), {}

    def run(split: str, n: int, draw_for) -> list[Episode]:
        episodes = generate(split, n, params, draw_for, taken, env)
        taken.update(config_key(e) for e in episodes)  # (a Prefect task may see a copy of `taken`)
        return episodes

    out["train"] = run("train", params.n_train, builder.train_draw)
    builder.set_train(out["train"])
    out["validation"] = run("validation", params.n_validation, builder.validation_draw)
    return out


def generate_test_splits(
    params: EpisodesParams, builder: SplitBuilder, built: dict[str, list[Episode]], generate=generate_split
) -> dict[str, list[Episode]]:
    """The three test splits from `episodes.test_seed`, defined relative to the `built` train split and
    disjoint from train and validation."""
    env, out = VirtualHomeEnv(), {}
    taken = {config_key(e) for eps in built.values() for e in eps}
    builder.set_train(built["train"])
    draws = {
        "in_distribution": (params.n_in_distribution, builder.in_distribution_draw),
        "novel_scenes": (params.n_novel_scenes, builder.novel_scenes_draw),
        "novel_tasks": (params.n_novel_tasks, builder.novel_tasks_draw),
    }
    for split, (n, draw_for) in draws.items():
        out[split] = generate(split, n, params, draw_for, taken, env)
        taken.update(config_key(e) for e in out[split])
    return out


def shortest_plan_gaps(splits: dict[str, list[Episode]], params: EpisodesParams) -> dict:
    """Expert length minus shortest length on the first `shortest_plan_episodes` small episodes
    (at most 2 predicates, at most 2 objects to move), in split order."""
    small = [
        e
        for s in SPLITS
        for e in splits.get(s, [])
        if len(e.goal.predicates) <= 2 and sum(p.count for p in e.goal.predicates if p.obj) <= 2
    ]
    small = small[: params.shortest_plan_episodes]
    env, gaps, expert, shortest, exhausted = VirtualHomeEnv(), [], [], [], 0
    for e in small:
        n = shortest_plan_length(e, params.shortest_plan_budget, env)
        if n is None:
            exhausted += 1
            continue
        gaps.append(len(e.expert_plan) - n)
        expert.append(len(e.expert_plan))
        shortest.append(n)
    return {
        "episodes": len(small),
        "solved": len(gaps),
        "budget_exhausted": exhausted,
        "budget": params.shortest_plan_budget,
        "gap": _stats(gaps),
        "gap_histogram": {str(k): v for k, v in sorted(Counter(gaps).items())},
        "optimal_fraction": round(sum(g == 0 for g in gaps) / len(gaps), 3) if gaps else None,
        "expert_length": _stats(expert),
        "shortest_length": _stats(shortest),
        "definition": "A* over walk/grab/open/close/switchon/switchoff/putin/putback on the goal-relevant ids; "
        "small = at most 2 predicates and at most 2 objects to move",
    }


def episodes_metrics(
    splits: dict[str, list[Episode]], check: dict, gaps: dict, held: HeldOut, params: EpisodesParams
) -> dict:
    lengths = {s: [len(e.expert_plan) for e in eps] for s, eps in splits.items()}
    total = sum(len(eps) for eps in splits.values())
    return {
        "seed": params.seed,
        "test_seed": params.test_seed,
        "episodes_per_split": {s: len(eps) for s, eps in splits.items()},
        "episodes_per_apartment": {
            s: dict(sorted(Counter(e.apartment for e in eps).items())) for s, eps in splits.items()
        },
        "predicates_per_split": {
            s: {str(k): v for k, v in sorted(Counter(len(e.goal.predicates) for e in eps).items())}
            for s, eps in splits.items()
        },
        "expert_success_rate": check["expert_plans_replayed"] / total if total else None,
        "expert_plans_replayed": check["expert_plans_replayed"],
        "plan_length": {
            "all": _stats([n for s in SPLITS for n in lengths.get(s, [])]),
            **{s: _stats(lengths[s]) for s in SPLITS if s in lengths},
        },
        "shortest_plan_gap": gaps,
        "held_out": {
            "apartments": list(held.apartments),
            "pairs": len(held.pairs),
            "placement_kinds": len(held.placements),
            "novel_scenes_in_held_out_apartments": check["novel_scenes_in_held_out_apartments"],
        },
        "train_signatures": check["train_signatures"],
    }


def write_and_publish(
    splits: dict[str, list[Episode]],
    params: EpisodesParams,
    out_dir: str | Path,
    held: HeldOut,
    gaps_fn=shortest_plan_gaps,
    check_with: tuple[str | Path, ...] = (),
) -> dict:
    """Write `splits`, check them (with the built splits in `check_with`) on the written files, compute the
    metrics, then publish `out_dir`."""
    with atomic_path(out_dir) as tmp:
        tmp.mkdir(parents=True)
        for s, eps in splits.items():
            pd.DataFrame([e.to_row() for e in eps]).to_parquet(tmp / f"{s}.parquet", index=False)
        # raises: nothing is published; the splits built here are replayed, the others only checked against
        check = check_splits((*check_with, tmp), params, replay=tuple(splits))
        gaps = gaps_fn(splits, params)
        metrics = episodes_metrics(splits, check, gaps, held, params)
    return metrics


def _builder(params: EpisodesParams):
    apartments = load_apartments(params)
    held = choose_held_out(apartments, params)
    return apartments, held, SplitBuilder(params, apartments, held)


# -- Prefect --------------------------------------------------------------------------------------
# No caching and no result persistence: every artifact is a DVC out.
_task = dict(cache_policy=NO_CACHE, persist_result=False, log_prints=False)


@task(name="load-apartments", **_task)
def load_apartments_task(params: EpisodesParams):
    return _builder(params)


@task(name="generate-split", task_run_name="generate-{split}", **_task)
def generate_split_task(split, n, params, draw_for, taken, env):
    return generate_split(split, n, params, draw_for, taken, env)


@task(name="write-check-publish", **_task)
def write_and_publish_task(splits, params, out_dir, held, check_with=()):
    return write_and_publish(splits, params, out_dir, held, check_with=check_with)


@flow(name="build-episodes", log_prints=False, persist_result=False, validate_parameters=False)
def build_episodes_flow(params: EpisodesParams, out_dir: str, metrics_path: str) -> dict:
    """Prefect flow of the build_episodes stage (train and validation); returns a summary for its timing record."""
    start = time.perf_counter()
    apartments, held, builder = load_apartments_task(params)
    splits = generate_all_splits(params, builder, generate=generate_split_task)
    generated = time.perf_counter()
    metrics = write_and_publish_task(splits, params, out_dir, held)
    write_json(metrics, metrics_path)
    return _summary(metrics, apartments, start, generated)


@flow(name="build-test-episodes", log_prints=False, persist_result=False, validate_parameters=False)
def build_test_episodes_flow(params: EpisodesParams, episodes_dir: str, out_dir: str, metrics_path: str) -> dict:
    """Prefect flow of the build_test_episodes stage (the three test splits, from `test_seed`)."""
    start = time.perf_counter()
    apartments, held, builder = load_apartments_task(params)
    splits = generate_test_splits(params, builder, load_splits(episodes_dir), generate=generate_split_task)
    generated = time.perf_counter()
    metrics = write_and_publish_task(splits, params, out_dir, held, check_with=(episodes_dir,))
    write_json(metrics, metrics_path)
    return _summary(metrics, apartments, start, generated)


def _summary(metrics: dict, apartments: list, start: float, generated: float) -> dict:
    return {
        "episodes": sum(metrics["episodes_per_split"].values()),
        "apartments": len(apartments),
        "generate_seconds": round(generated - start, 2),
        "check_and_metrics_seconds": round(time.perf_counter() - generated, 2),
    }
