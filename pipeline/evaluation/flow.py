"""Prefect flows of the `tune` and `evaluate` stages."""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import pandas as pd
from prefect import flow

from pipeline.config import Params
from pipeline.evaluation.runner import EvalSpec, JobGroup, components, make_task_runner, run_groups
from pipeline.evaluation.thresholds import critic_grids, validation_candidates
from pipeline.io import read_parquet, write_json
from pipeline.records import read_records, summarize


def spread(rows: list, limit: int | None) -> list:
    """`limit` rows evenly spaced through `rows`, in order (all when `limit` is None or not smaller).
    The split files are written in blocks (Novel Tasks' longer conjunctions first, then its held-out pairs;
    Novel Scenes' held-out apartments first), so a prefix would test one kind of episode per split."""
    if not limit or limit >= len(rows):
        return list(rows)
    return [rows[i * len(rows) // limit] for i in range(limit)]


def episode_rows(episodes_dir: str, split: str, limit: int | None) -> list[dict]:
    df = read_parquet(Path(episodes_dir) / f"{split}.parquet", f"{split} episodes")
    return spread(df.to_dict("records"), limit)


def best_setting(scores: dict[float, tuple[float, float]], prefer: str) -> float:
    """The grid value with the best (SR, goal progress); remaining ties go to the `prefer`red end
    ("low": the looser C_Q threshold, "high": the larger beta, closer to the planner's own ranking)."""
    sign = -1 if prefer == "low" else 1
    return max(scores, key=lambda v: (*scores[v], sign * v))


def make_spec(
    params: Params,
    planner_dir: str,
    critic_dirs: dict[str, str],
    tau: float,
    beta: float,
    dgap_threshold: float | None = None,
    feasibility_threshold: float | None = None,
) -> EvalSpec:
    """feasibility_threshold: C_F's, as tuned (None: params.evaluation.feasibility_threshold). Tuned values of a
    params key go into the spec's evaluation settings; DGAP's threshold, which no params key holds, is a spec
    field of its own."""
    evaluation = params.evaluation.model_dump()
    if feasibility_threshold is not None:
        evaluation["feasibility_threshold"] = float(feasibility_threshold)
    return EvalSpec(
        params.planner.backend.model_dump(),
        planner_dir,
        params.planner.num_candidates,
        dict(critic_dirs),
        evaluation,
        tau,
        beta,
        dgap_threshold,
        params.critics.scoring.model_dump(),
    )


def spec_from_tuning(params: Params, planner_dir: str, critic_dirs: dict[str, str], tuning: dict) -> EvalSpec:
    """`make_spec` with the values the `tune` stage chose (`reports/tuning.json`, read as a dict)."""
    return make_spec(
        params,
        planner_dir,
        critic_dirs,
        tuning["tau"],
        tuning["beta"],
        tuning.get("dgap_threshold"),
        tuning.get("feasibility_threshold"),
    )


@flow(name="tune-tau-beta", log_prints=False, persist_result=False)
def tune_flow(
    params: Params,
    episodes_dir: str,
    planner_dir: str,
    critic_dirs: dict[str, str],
    critic_data_dir: str,
    records_dir: str,
    report_path: str,
    curve_path: str,
) -> dict:
    """Choose tau (C_Q threshold), then beta (Eq. 3 temperature), then C_F's threshold, one after the other, by
    DDCG's SR on validation episodes (ties broken by goal progress); tau and beta are searched at
    params.evaluation.feasibility_threshold. tau's grid is C_Q's own score percentiles on the validation
    candidates (`threshold_percentiles`) and no threshold; DGAP's threshold gets its own search on its own
    score's percentiles, at the tuned beta that its Eq. 3 shares with DDCG (pipeline.evaluation.thresholds).
    The episode end is the same for all (EPISODE_END).
    Every setting's episodes run on one pool of workers, so the planner's and critics' caches of a state that two
    settings reach serve both; the settings of one search (tau's grid, then beta's, then C_F's with DGAP's) are
    one job list, so no setting waits for another's last episodes."""
    ev = params.evaluation
    runner = make_task_runner(ev.task_runner, ev.workers, ev.dask_address)
    search = tune_search if runner is None else tune_search.with_options(task_runner=runner)
    result = search(
        params, episodes_dir, planner_dir, critic_dirs, critic_data_dir, records_dir, in_flow=runner is not None
    )
    Path(curve_path).parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(result["curve"]).to_csv(curve_path, index=False)
    write_json(result, report_path)
    return result


@flow(name="tune-search", log_prints=False, persist_result=False)
def tune_search(
    params: Params,
    episodes_dir: str,
    planner_dir: str,
    critic_dirs: dict[str, str],
    critic_data_dir: str,
    records_dir: str,
    in_flow: bool,
) -> dict:
    ev = params.evaluation
    rows = {"validation": episode_rows(episodes_dir, "validation", ev.validation_episodes)}
    curve = []
    # the scorers the agents use online (components() loads them as a worker does)
    _, critics = components(make_spec(params, planner_dir, critic_dirs, 0.0, 1.0))
    grids = critic_grids(critics, validation_candidates(critic_data_dir), ev.threshold_percentiles)

    def score_all(settings: list[tuple]) -> list[tuple[float, float]]:
        """(SR, goal progress) on validation of each (tau, beta, method, C_F threshold) setting, all run as one job
        list on the pool (a setting waits for no other). Goal progress: with a weak planner SR ties at 0 across the
        grid, and the share of goal conditions reached still tells the thresholds apart."""
        groups = []
        for tau, beta, method, threshold in settings:
            spec = make_spec(
                params, planner_dir, critic_dirs, tau, beta, dgap_threshold=tau, feasibility_threshold=threshold
            )
            name = f"tau{tau:g}_beta{beta:g}" + ("" if threshold == ev.feasibility_threshold else f"_cf{threshold:g}")
            groups.append(JobGroup(spec, [(method, "validation")], rows, Path(records_dir) / name))
        found = run_groups(
            groups, task_runner=ev.task_runner, workers=ev.workers, dask_address=ev.dask_address, in_flow=in_flow
        )
        out = []
        for (tau, beta, method, threshold), paths in zip(settings, found):
            s = summarize(read_records(paths[(method, "validation")]))
            curve.append(
                {
                    "method": method,
                    "tau": tau,
                    "beta": beta,
                    "feasibility_threshold": threshold,
                    "sr": s["sr"],
                    "goal_progress": s["goal_progress"],
                    "exec_step": s["exec_step"],
                    "mean_steps": s["mean_steps"],
                }
            )
            out.append((s["sr"], s["goal_progress"] or 0.0))
        return out

    cf0 = ev.feasibility_threshold
    beta0 = ev.beta_grid[len(ev.beta_grid) // 2]
    taus = grids["tau"]["grid"]
    tau_score = dict(zip(taus, score_all([(t, beta0, "ddcg", cf0) for t in taus])))
    best_tau = best_setting(tau_score, "low")
    betas = [b for b in ev.beta_grid if b != beta0]
    found = score_all([(best_tau, b, "ddcg", cf0) for b in betas])
    beta_score = {beta0: tau_score[best_tau], **dict(zip(betas, found))}
    best_beta = best_setting(beta_score, "high")
    # C_F's threshold and DGAP's single-score threshold (its own search, so the baseline is tuned as fairly as
    # DDCG) both need only tau and beta: one job list
    cfs = [th for th in ev.feasibility_threshold_grid if th != cf0]
    dgaps = grids["dgap_threshold"]["grid"]
    found = score_all([(best_tau, best_beta, "ddcg", th) for th in cfs] + [(t, best_beta, "dgap", cf0) for t in dgaps])
    cf_score = {cf0: beta_score[best_beta], **dict(zip(cfs, found[: len(cfs)]))}
    best_cf = best_setting(cf_score, "low")
    ddcg_best = cf_score[best_cf]
    dgap_score = dict(zip(dgaps, found[len(cfs) :]))
    best_dgap = best_setting(dgap_score, "low")
    result = {
        "tau": best_tau,
        "beta": best_beta,
        "feasibility_threshold": best_cf,
        "validation_sr": ddcg_best[0],
        "validation_goal_progress": ddcg_best[1],
        "dgap_threshold": best_dgap,
        "dgap_validation_sr": dgap_score[best_dgap][0],
        "validation_episodes": len(rows["validation"]),
        "threshold_grids": grids,
        "curve": curve,
    }
    return result


@dataclass(frozen=True)
class MoreJobs:
    """Jobs for the evaluate flow's pool after its main ones: `methods` on `splits` of `episodes_dir`, reading
    `critic_dirs`, records under `records_dir`."""

    methods: list[str]
    splits: list[str]
    episodes_dir: str
    critic_dirs: dict[str, str]
    records_dir: str


@flow(name="evaluate-methods", log_prints=False, persist_result=False)
def evaluate_flow(
    params: Params,
    methods: list[str],
    splits: list[str],
    episodes_dir: str,
    planner_dir: str,
    critic_dirs: dict[str, str],
    tuning_path: str,
    records_dir: str | dict[str, str],
    program_writer_dir: str | None = None,
    more: list[MoreJobs] | None = None,
) -> dict:
    """`records_dir`: one folder, or a folder per method (main methods and ablations run in one pool, so a chunk
    of episodes runs every method in one process and its planner and critic caches serve them all).
    `program_writer_dir`: the local backend's program writer, which ProgPrompt and Tree-Planner need there.
    `more`: further jobs on the same pool, queued after the main ones (one pool start, and a short tail)."""
    tuning = json.loads(Path(tuning_path).read_text())
    ev = params.evaluation

    def group(methods, splits, episodes_dir, critic_dirs, records_dir, writer=None) -> JobGroup:
        rows = {s: episode_rows(episodes_dir, s, ev.episodes_per_split) for s in splits}
        spec = replace(spec_from_tuning(params, planner_dir, critic_dirs, tuning), program_writer_dir=writer)
        return JobGroup(spec, [(m, s) for m in methods for s in splits], rows, records_dir)

    groups = [group(methods, splits, episodes_dir, critic_dirs, records_dir, program_writer_dir)]
    groups += [group(j.methods, j.splits, j.episodes_dir, j.critic_dirs, j.records_dir) for j in more or []]
    found = run_groups(groups, task_runner=ev.task_runner, workers=ev.workers, dask_address=ev.dask_address)
    return {f"{m}/{s}": str(p) for paths in found for (m, s), p in paths.items()}
