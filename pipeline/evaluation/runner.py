"""Run methods x splits as Prefect tasks and write per-episode records incrementally.

Records go to `<records_dir>/<method>/<split>.jsonl`, one JSON object per finished episode,
appended as chunks complete. A killed run resumes: episodes already in the file are skipped,
and because each episode's seed derives from (seed, method, episode id) and the local planner
decodes deterministically, the finished file is the same as an uninterrupted run's.
"""
from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

from prefect import flow, task
from prefect.futures import as_completed
from prefect.task_runners import ProcessPoolTaskRunner, ThreadPoolTaskRunner
from tqdm import tqdm

from pipeline.tasks.episode import Episode


@dataclass(frozen=True)
class EvalSpec:
    """Everything a worker process needs to build the planner, critics and agents (picklable)."""

    planner_backend: dict
    planner_dir: str
    num_candidates: int
    critic_dirs: dict = field(default_factory=dict)  # feasibility / quality / dgap -> checkpoint dir
    evaluation: dict = field(default_factory=dict)  # EvaluationParams dump
    tau: float = 8.0
    beta: float = 1.0
    dgap_threshold: float | None = None  # None: tau
    scoring: dict = field(default_factory=dict)  # CriticScoringParams dump (batching, int8, cache)
    torch_threads: int = 1


def episode_seed(seed: int, method: str, episode_id: str) -> int:
    return int.from_bytes(hashlib.sha256(f"{seed}/{method}/{episode_id}".encode()).digest()[:4], "little")


_COMPONENTS: dict = {}  # per process: (planner, critics) by spec, so a worker loads models once


def components(spec: EvalSpec):
    key = (json.dumps(spec.planner_backend, sort_keys=True), spec.planner_dir, json.dumps(spec.critic_dirs, sort_keys=True))
    if key not in _COMPONENTS:
        import torch

        from pipeline.config import CriticScoringParams, PlannerBackend
        from pipeline.critics.scorer import load_critic_from_params
        from pipeline.planners.local import LocalPlanner
        from pipeline.planners.registry import make_planner

        torch.set_num_threads(spec.torch_threads)
        backend = PlannerBackend(**spec.planner_backend)
        planner = make_planner(backend, local_factory=lambda: LocalPlanner(spec.planner_dir, num_beams=spec.num_candidates))
        scoring = CriticScoringParams(**spec.scoring)
        critics = {name: load_critic_from_params(path, scoring) for name, path in spec.critic_dirs.items()}
        _COMPONENTS.clear()
        _COMPONENTS[key] = (planner, critics)
    return _COMPONENTS[key]


def run_episodes(spec: EvalSpec, method: str, rows: list[dict]) -> list[dict]:
    from pipeline.agents.registry import make_agent
    from pipeline.agents.rollout import rollout
    from pipeline.config import EvaluationParams

    planner, critics = components(spec)
    ev = EvaluationParams(**spec.evaluation)
    kwargs = {"n_plans": ev.tree_planner_plans} if method == "tree_planner" else {}
    agent = make_agent(method, planner, critics, ev, tau=spec.tau, beta=spec.beta, dgap_threshold=spec.dgap_threshold,
                       n_candidates=spec.num_candidates, **kwargs)
    out = []
    for row in rows:
        ep = Episode.from_row(row)
        rec = rollout(ep, agent, ev.max_steps, episode_seed(ev.seed, method, ep.episode_id))
        out.append(rec.to_dict())
    return out


@task(name="run-episodes", retries=0, persist_result=False)
def run_episodes_task(spec: EvalSpec, method: str, rows: list[dict]) -> list[dict]:
    return run_episodes(spec, method, rows)


def read_records(path: Path) -> list[dict]:
    """Finished records; a line cut off by a kill is dropped (and redone)."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def _finalise(path: Path, order: list[str]) -> None:
    recs = {r["episode_id"]: r for r in read_records(path)}
    rank = {e: i for i, e in enumerate(order)}
    lines = [json.dumps(recs[e], sort_keys=True) for e in sorted(recs, key=lambda e: rank.get(e, len(rank)))]
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(line + "\n" for line in lines))
    os.replace(tmp, path)


def _append(path: Path, recs: list[dict]) -> None:
    with open(path, "a") as f:
        for r in recs:
            f.write(json.dumps(r, sort_keys=True) + "\n")


# Module level, closing over nothing: worker processes unpickle the task with the flow's context,
# and a closure holding a tqdm bar does not survive that.
@flow(name="evaluate-episodes", log_prints=False, persist_result=False)
def fan_out(spec: EvalSpec, pending_file: str, paths: dict[str, str]) -> None:
    # the episodes travel in a file: flow parameters go to the Prefect API, which refuses large ones (HTTP 422)
    pending = json.loads(Path(pending_file).read_text())
    bar = tqdm(total=sum(len(rows) for _, _, rows in pending), desc="episodes", mininterval=5)
    futures = {run_episodes_task.submit(spec, m, rows): (m, s) for m, s, rows in pending}
    for fut in as_completed(list(futures)):
        m, s = futures[fut]
        recs = fut.result()
        _append(Path(paths[f"{m}/{s}"]), recs)
        bar.update(len(recs))
    bar.close()


def make_task_runner(kind: str, workers: int):
    if kind == "processes":
        return ProcessPoolTaskRunner(max_workers=workers)
    if kind == "threads":
        return ThreadPoolTaskRunner(max_workers=workers)
    if kind == "dask":
        try:
            from prefect_dask import DaskTaskRunner
        except ImportError:
            raise RuntimeError("evaluation.task_runner 'dask' needs `pip install prefect-dask`") from None
        return DaskTaskRunner(cluster_kwargs={"n_workers": workers, "threads_per_worker": 1})
    return None  # sequential


def run_jobs(jobs: list[tuple[str, str]], episodes: dict[str, list[dict]], spec: EvalSpec, records_dir: str | Path,
             chunk_size: int = 4, task_runner: str = "processes", workers: int = 2) -> dict[tuple[str, str], Path]:
    """Evaluate each (method, split) job; returns the records file of each."""
    records_dir = Path(records_dir)
    paths, pending = {}, []
    for method, split in jobs:
        path = records_dir / method / f"{split}.jsonl"
        path.parent.mkdir(parents=True, exist_ok=True)
        paths[(method, split)] = path
        done = {r["episode_id"] for r in read_records(path)}
        _finalise(path, [r["episode_id"] for r in episodes[split]])  # drop a cut-off last line
        todo = [r for r in episodes[split] if r["episode_id"] not in done]
        for i in range(0, len(todo), chunk_size):
            pending.append((method, split, todo[i:i + chunk_size]))
    runner = make_task_runner(task_runner, workers)
    if runner is None:
        bar = tqdm(total=sum(len(rows) for _, _, rows in pending), desc="episodes", mininterval=5)
        for method, split, rows in pending:
            _append(paths[(method, split)], run_episodes(spec, method, rows))
            bar.update(len(rows))
        bar.close()
    elif pending:
        pending_file = records_dir / ".pending.json"
        pending_file.write_text(json.dumps(pending))
        try:
            fan_out.with_options(task_runner=runner)(spec, str(pending_file), {f"{m}/{s}": str(p) for (m, s), p in paths.items()})
        finally:
            pending_file.unlink(missing_ok=True)
    for (method, split), path in paths.items():
        _finalise(path, [r["episode_id"] for r in episodes[split]])
    return paths
