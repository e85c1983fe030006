"""Run methods x splits as Prefect tasks and write per-episode records incrementally.

Records go to `<records_dir>/<method>/<split>.jsonl`, one JSON object per finished episode,
appended as chunks complete. A killed run resumes: episodes already in the file are skipped,
and because each episode's seed derives from (seed, method, episode id) and the local planner
decodes deterministically, the finished file is the same as an uninterrupted run's.

Each record carries `run_key` (a hash of the params that decide an outcome, of the bytes of the
planner and critic checkpoints, and of the `pipeline` package's code) and `episode_hash` (its episode
row). Only records whose keys match the current run are resumed; the others (a retrained critic, a
changed param, changed code, a rebuilt episode) are dropped and redone, so the records dirs can be DVC
`persist` outs without mixing two runs.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

from prefect import flow, task
from prefect.futures import as_completed
from prefect.task_runners import ProcessPoolTaskRunner, ThreadPoolTaskRunner
from tqdm import tqdm

from pipeline.records import append_records, read_records, records_path, write_records
from pipeline.tasks.episode import Episode


@dataclass(frozen=True)
class EvalSpec:
    """Everything a worker process needs to build the planner, critics and agents (picklable)."""

    planner_backend: dict
    planner_dir: str
    num_candidates: int
    critic_dirs: dict = field(default_factory=dict)  # feasibility / quality / dgap -> checkpoint dir
    evaluation: dict = field(default_factory=dict)  # EvaluationParams dump
    tau: float | None = None  # tune's choice (reports/tuning.json); DDCG and DGAP refuse to run without it
    beta: float | None = None
    dgap_threshold: float | None = None  # None: tau
    scoring: dict = field(default_factory=dict)  # CriticScoringParams dump (batching, int8, cache)
    torch_threads: int = 1
    program_writer_dir: str | None = None  # the local backend's program writer (ProgPrompt, Tree-Planner)


def episode_seed(seed: int, method: str, episode_id: str) -> int:
    return int.from_bytes(hashlib.sha256(f"{seed}/{method}/{episode_id}".encode()).digest()[:4], "little")


# evaluation params that choose which or how many episodes run, or where, and not what happens in one
# (the tune stage's grids only choose the settings, and those are in the spec themselves)
_NOT_OUTCOME = (
    "episodes_per_split",
    "validation_episodes",
    "task_runner",
    "workers",
    "dask_address",
    "methods",
    "threshold_percentiles",
    "beta_grid",
    "feasibility_threshold_grid",
)


def _digest(path: Path) -> bytes:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.digest()


CODE_ROOT = Path(__file__).resolve().parents[1]  # the `pipeline` package


def code_digest(root: Path | None = None) -> bytes:
    """Hash of every module of the package: DVC reruns a stage when its code changes, and records written by
    the old code must not be resumed then (a comment edit redoes them too: the safe side)."""
    root = CODE_ROOT if root is None else root
    h = hashlib.sha256()
    for f in sorted(root.rglob("*.py")):
        h.update(f.relative_to(root).as_posix().encode() + b"\0" + _digest(f))
    return h.digest()


def run_key(spec: EvalSpec) -> str:
    """Hash of what decides an episode's outcome: the spec (less _NOT_OUTCOME), every checkpoint file, the code."""
    h = hashlib.sha256(code_digest())
    public = {**asdict(spec), "evaluation": {k: v for k, v in spec.evaluation.items() if k not in _NOT_OUTCOME}}
    h.update(json.dumps(public, sort_keys=True, default=str).encode())
    writer = [spec.program_writer_dir] if spec.program_writer_dir else []
    for d in [spec.planner_dir, *writer, *(spec.critic_dirs[k] for k in sorted(spec.critic_dirs))]:
        root = Path(d)
        for f in sorted(root.rglob("*")) if root.is_dir() else []:
            if f.is_file():
                h.update(f.relative_to(root).as_posix().encode() + b"\0" + _digest(f))
    return h.hexdigest()[:16]


def episode_hash(row: dict) -> str:
    return hashlib.sha256(json.dumps(row, sort_keys=True, default=str).encode()).hexdigest()[:16]


_COMPONENTS: dict = {}  # per process: (planner, critics) by spec, so a worker loads models once


def components(spec: EvalSpec):
    key = (
        json.dumps(spec.planner_backend, sort_keys=True),
        spec.planner_dir,
        json.dumps(spec.critic_dirs, sort_keys=True),
    )
    if key not in _COMPONENTS:
        import torch

        from pipeline.config import CriticScoringParams, PlannerBackend
        from pipeline.critics.scorer import load_critic_from_params
        from pipeline.planners.local import LocalPlanner
        from pipeline.planners.registry import make_planner

        torch.set_num_threads(spec.torch_threads)
        backend = PlannerBackend(**spec.planner_backend)
        planner = make_planner(
            backend, local_factory=lambda: LocalPlanner(spec.planner_dir, num_beams=spec.num_candidates)
        )
        scoring = CriticScoringParams(**spec.scoring)
        critics = {name: load_critic_from_params(path, scoring) for name, path in spec.critic_dirs.items()}
        _COMPONENTS.clear()
        _COMPONENTS[key] = (planner, critics)
    return _COMPONENTS[key]


_WRITERS: dict = {}  # per process: the program writer by directory


def program_writer(spec: EvalSpec):
    """The local backend's program writer, loaded once per process; None for the chat backends (their planner
    writes programs) or when the spec names none."""
    if spec.program_writer_dir is None or spec.planner_backend.get("type", "local") != "local":
        return None
    if spec.program_writer_dir not in _WRITERS:
        from pipeline.planners.program_writer import ProgramWriter

        _WRITERS.clear()
        _WRITERS[spec.program_writer_dir] = ProgramWriter(spec.program_writer_dir)
    return _WRITERS[spec.program_writer_dir]


def run_episodes(spec: EvalSpec, method: str, rows: list[dict], key: str = "") -> list[dict]:
    from pipeline.agents.registry import OPEN_LOOP, make_agent
    from pipeline.agents.rollout import rollout
    from pipeline.config import EvaluationParams

    planner, critics = components(spec)
    ev = EvaluationParams(**spec.evaluation)
    agent = make_agent(
        method,
        planner,
        critics,
        ev,
        tau=spec.tau,
        beta=spec.beta,
        dgap_threshold=spec.dgap_threshold,
        n_candidates=spec.num_candidates,
        program_writer=program_writer(spec) if method in OPEN_LOOP else None,
    )
    out = []
    for row in rows:
        ep = Episode.from_row(row)
        rec = rollout(ep, agent, ev.step_limit(len(ep.expert_plan)), episode_seed(ev.seed, method, ep.episode_id))
        out.append({**rec.to_dict(), "run_key": key, "episode_hash": episode_hash(row)})
    return out


def run_methods(spec: EvalSpec, methods: list[str], rows: list[dict], key: str = "") -> list[tuple[str, list[dict]]]:
    """The same episodes for each method in turn, in one process: where two methods reach the same state,
    the planner's and critics' caches answer the second."""
    return [(method, run_episodes(spec, method, rows, key)) for method in methods]


@task(name="run-episodes", retries=0, persist_result=False)
def run_methods_task(spec: EvalSpec, methods: list[str], rows: list[dict], key: str) -> list[tuple[str, list[dict]]]:
    return run_methods(spec, methods, rows, key)


def _finalise(path: Path, rows: list[dict], key: str) -> int:
    """Rewrite the file with the current run's records in episode order (a cut-off last line, records
    of another run and of episodes not asked for are dropped); returns how many were dropped."""
    wanted = {r["episode_id"]: episode_hash(r) for r in rows}
    found = read_records(path)
    recs = {
        r["episode_id"]: r
        for r in found
        if r.get("run_key") == key and wanted.get(r["episode_id"]) == r.get("episode_hash")
    }
    rank = {e: i for i, e in enumerate(wanted)}
    write_records(path, [recs[e] for e in sorted(recs, key=rank.__getitem__)])
    return len(found) - len(recs)


# Module level, closing over nothing: worker processes unpickle the task with the flow's context,
# and a closure holding a tqdm bar does not survive that.
@flow(name="evaluate-episodes", log_prints=False, persist_result=False)
def fan_out(specs: list[EvalSpec], pending_file: str, paths: list[dict[str, str]], keys: list[str]) -> None:
    # the episodes travel in a file: flow parameters go to the Prefect API, which refuses large ones (HTTP 422)
    submit_pending(specs, json.loads(Path(pending_file).read_text()), paths, keys)


@contextmanager
def api_shared_with_workers() -> Iterator[None]:
    """Inside a flow: worker processes spawned meanwhile (a ProcessPoolTaskRunner's) talk to this process's
    Prefect API. Spawned without PREFECT_API_URL, each worker would start an ephemeral server of its own, slow to
    start and costly while it runs (docs/speed.md)."""
    if os.environ.get("PREFECT_API_URL"):
        yield
        return
    from prefect.client.orchestration import get_client

    with get_client(sync_client=True) as client:
        os.environ["PREFECT_API_URL"] = str(client.api_url)
    try:
        yield
    finally:  # a later flow in this process may run on another ephemeral server (tests do)
        os.environ.pop("PREFECT_API_URL", None)


def submit_pending(specs: list[EvalSpec], pending: list, paths: list[dict[str, str]], keys: list[str]) -> None:
    """The work units (group, methods, split, rows) as tasks of the current flow's task runner, in order;
    records are appended as units complete. `specs`, `paths` and `keys` are per group."""
    bar = tqdm(total=_runs(pending), desc="episodes", mininterval=5)
    with api_shared_with_workers():  # workers are spawned as the units are submitted
        futures = {run_methods_task.submit(specs[g], ms, rows, keys[g]): (g, s) for g, ms, s, rows in pending}
    for fut in as_completed(list(futures)):
        g, s = futures[fut]
        for m, recs in fut.result():
            append_records(Path(paths[g][f"{m}/{s}"]), recs)
            bar.update(len(recs))
    bar.close()


def _runs(pending: list) -> int:
    return sum(len(methods) * len(rows) for _, methods, _, rows in pending)


def _chunks(todo: dict[str, dict[str, list[str]]], episodes: dict[str, list[dict]], chunk_size: int) -> list:
    """(methods, split, rows) work units: up to chunk_size episodes of one split, each still to be run by
    the same methods (all of them, unless a killed run left some done)."""
    pending = []
    for split, need in todo.items():
        by_methods: dict[tuple[str, ...], list[dict]] = {}
        for row in episodes[split]:
            if row["episode_id"] in need:
                by_methods.setdefault(tuple(need[row["episode_id"]]), []).append(row)
        for methods, rows in by_methods.items():
            for i in range(0, len(rows), chunk_size):
                pending.append((list(methods), split, rows[i : i + chunk_size]))
    return pending


def make_task_runner(kind: str, workers: int | None, dask_address: str | None = None):
    if kind != "sequential" and workers is None and not (kind == "dask" and dask_address):
        raise ValueError(f"task_runner {kind!r} needs `workers` (params.yaml's evaluation.workers)")
    if kind == "processes":
        return ProcessPoolTaskRunner(max_workers=workers)
    if kind == "threads":
        return ThreadPoolTaskRunner(max_workers=workers)
    if kind == "dask":
        try:
            from prefect_dask import DaskTaskRunner
        except ImportError:
            raise RuntimeError("evaluation.task_runner 'dask' needs `pip install prefect-dask`") from None
        if dask_address:  # an existing cluster takes the work (its workers need this package and the models)
            return DaskTaskRunner(address=dask_address)
        return DaskTaskRunner(cluster_kwargs={"n_workers": workers, "threads_per_worker": 1})
    return None  # sequential


@dataclass(frozen=True)
class JobGroup:
    """(method, split) jobs that share a spec, their episodes by split and where their records go: `records_dir`,
    or `records_dir[method]` (methods with records in different places still share work units)."""

    spec: EvalSpec
    jobs: list[tuple[str, str]]
    episodes: dict[str, list[dict]]
    records_dir: str | Path | dict[str, str | Path]

    def dir_of(self, method: str) -> Path:
        return Path(self.records_dir[method] if isinstance(self.records_dir, dict) else self.records_dir)


def _prepare(group: JobGroup, chunk_size: int) -> tuple[str, dict[tuple[str, str], Path], list]:
    """The group's run key, records file per job (records of another run dropped) and work units still to run."""
    key = run_key(group.spec)
    paths: dict[tuple[str, str], Path] = {}
    todo: dict[str, dict[str, list[str]]] = {}  # split -> episode id -> methods still to run it
    for method, split in group.jobs:
        path = records_path(group.dir_of(method), method, split)
        path.parent.mkdir(parents=True, exist_ok=True)
        paths[(method, split)] = path
        dropped = _finalise(path, group.episodes[split], key)
        if dropped:
            print(
                f"{path}: {dropped} records of another run (models, params or episodes changed) dropped; redoing them"
            )
        done = {r["episode_id"] for r in read_records(path)}
        for r in group.episodes[split]:
            if r["episode_id"] not in done:
                todo.setdefault(split, {}).setdefault(r["episode_id"], []).append(method)
    return key, paths, _chunks(todo, group.episodes, chunk_size)


def run_groups(
    groups: list[JobGroup],
    chunk_size: int = 4,
    *,
    task_runner: str,
    workers: int | None = None,
    dask_address: str | None = None,
    in_flow: bool = False,
) -> list[dict[tuple[str, str], Path]]:
    """Every group's jobs as one list of work units on one pool (a group's units in order, the groups in the
    order given, so short groups last keep the pool's tail short); returns each group's records file per job.
    `task_runner`, `workers` and `dask_address` are params.yaml's `evaluation` ones (`workers` unused by
    "sequential"). `in_flow`: the work units go to the task runner of the flow this is called in, whose workers
    (and their planner and critic caches) outlive the call, instead of to a pool of their own."""
    prepared = [_prepare(g, chunk_size) for g in groups]
    specs = [g.spec for g in groups]
    keys = [k for k, _, _ in prepared]
    files = [{f"{m}/{s}": str(p) for (m, s), p in paths.items()} for _, paths, _ in prepared]
    pending = [(i, *unit) for i, (_, _, units) in enumerate(prepared) for unit in units]
    runner = None if in_flow else make_task_runner(task_runner, workers, dask_address)
    if in_flow:
        if pending:
            submit_pending(specs, pending, files, keys)
    elif runner is None:
        bar = tqdm(total=_runs(pending), desc="episodes", mininterval=5)
        for g, methods, split, rows in pending:
            for method, recs in run_methods(specs[g], methods, rows, keys[g]):
                append_records(Path(files[g][f"{method}/{split}"]), recs)
                bar.update(len(recs))
        bar.close()
    elif pending:
        first = groups[pending[0][0]]
        pending_file = first.dir_of(first.jobs[0][0]) / ".pending.json"
        pending_file.write_text(json.dumps(pending))
        try:
            fan_out.with_options(task_runner=runner)(specs, str(pending_file), files, keys)
        finally:
            pending_file.unlink(missing_ok=True)
    for group, (key, paths, _) in zip(groups, prepared):
        for (method, split), path in paths.items():
            _finalise(path, group.episodes[split], key)
    return [paths for _, paths, _ in prepared]


def run_jobs(
    jobs: list[tuple[str, str]],
    episodes: dict[str, list[dict]],
    spec: EvalSpec,
    records_dir: str | Path | dict[str, str | Path],
    chunk_size: int = 4,
    **runner_args,
) -> dict[tuple[str, str], Path]:
    """Evaluate each (method, split) job of one spec (`run_groups` with one group); returns the records file of each."""
    return run_groups([JobGroup(spec, jobs, episodes, records_dir)], chunk_size, **runner_args)[0]
