"""Prefect flow of the `report` stage: tables, plots and DVC metrics from the per-episode records."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
from prefect import flow

from pipeline.io import write_json
from pipeline.records import read_records_dir
from pipeline.reports.expert_agreement import DEFINITIONS as AGREEMENT_DEFINITIONS
from pipeline.reports.critic_use import rejection_shares
from pipeline.reports.expert_agreement import expert_agreements
from pipeline.reports.planner import DEFINITIONS, planner_metrics
from pipeline.reports.plots import plot_sr_by_method, plot_sr_vs_tau
from pipeline.reports.tables import failures_table, pooled_records, sr_counts, summarize, summary_frame, write_tables
from pipeline.tasks.generator import TEST_SPLITS
from pipeline.tasks.splits import load_splits


def collect(records_dirs: list[str]) -> dict[tuple[str, str], list[dict]]:
    out = {}
    for d in records_dirs:
        out.update(read_records_dir(d))
    return out


def _r(x, digits=2):
    return round(x, digits) if isinstance(x, float) else x


@flow(name="report", log_prints=False, persist_result=False)
def report_flow(
    records_dirs: list[str],
    provenance: str,
    tuning_path: str,
    curve_path: str,
    out_dir: str,
    reasons: dict[str, str] | None = None,
    episodes_dirs: list[str] | None = None,
    workers: int = 1,
) -> dict:
    """reasons: method -> why it has no records (printed in its cells; other methods without records: "not run").
    episodes_dirs: where the split files are; with them, planner_metrics.json also says how often the planner
    proposed the expert's next action on the states that `lid` and `ddcg` visited, replayed over `workers`
    processes."""
    out = Path(out_dir)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    jobs = collect(records_dirs)
    tests = write_tables(jobs, provenance, out, reasons or {})
    summary = summary_frame(jobs)
    failures = failures_table(jobs)
    failures.to_csv(out / "failures_by_error_type.csv")
    (out / "failures_by_error_type.md").write_text(
        "# Failed simulator steps by error type (all evaluated splits)\n\n" + failures.to_markdown() + "\n"
        if len(failures)
        else "# Failed simulator steps by error type\n\nnone\n"
    )
    plot_sr_by_method(summary, out / "plots" / "sr_by_method.png")
    curve = pd.read_csv(curve_path)
    plot_sr_vs_tau(curve, out / "plots" / "sr_vs_tau.png")
    cols = ["method", "split", "sr", "sr_ci_low", "sr_ci_high", "exec_step", "exec_episode"]
    summary.reindex(columns=cols).to_csv(out / "plots" / "sr_by_method.csv", index=False)
    # every method's split also carries the step-limit, repeat and top-1 counts (pipeline.reports.planner);
    # for a critic-guided method top1_* counts only the top-1 proposals that the critics let through to be sent
    metrics = {
        f"{m}/{s}": {
            k: _r(v)
            for k, v in {
                **planner_metrics(recs),
                **summarize(recs),
                **sr_counts(recs),
                **rejection_shares(recs),
            }.items()
            if k not in ("failures_by_error_type",)
        }
        for (m, s), recs in sorted(jobs.items())
    }
    for m in sorted({m for m, _ in jobs}):
        pooled = pooled_records(jobs, m)
        if pooled:
            c = sr_counts(pooled)
            metrics[f"{m}/pooled"] = {
                "episodes": len(pooled),
                "sr": _r(100.0 * c["successes"] / len(pooled)),
                **{k: _r(v) for k, v in c.items()},
            }
    # raw and Holm p of every paired test against DDCG, so `dvc metrics diff` shows them
    metrics["paired_vs_ddcg"] = {
        table: {f"{m}/{s}": {k: _r(v, 6) for k, v in t.as_dict().items()} for (m, s), t in t_tests.items()}
        for table, t_tests in tests.items()
    }
    metrics["tuning"] = {k: v for k, v in json.loads(Path(tuning_path).read_text()).items() if k != "curve"}
    write_json(metrics, out / "eval_metrics.json")
    # the planner alone (lid) per split, from its records only; `definitions` says what each key measures
    planner = {
        s: {k: _r(v) for k, v in planner_metrics(jobs[("lid", s)]).items()}
        for s in ("validation", *TEST_SPLITS)
        if jobs.get(("lid", s))
    }
    definitions = dict(DEFINITIONS)
    if episodes_dirs:
        episodes = {e.episode_id: e for eps in load_splits(*episodes_dirs).values() for e in eps}
        replay = {f"{m}/{s}": jobs[(m, s)] for s in planner for m in ("lid", "ddcg") if jobs.get((m, s))}
        for name, agreement in expert_agreements(replay, episodes, workers).items():
            m, s = name.split("/")
            planner[s][f"expert_on_{m}_states"] = {k: _r(v) for k, v in agreement.items()}
        definitions["expert_on_<method>_states"] = AGREEMENT_DEFINITIONS
    write_json({**planner, "definitions": definitions}, out / "planner_metrics.json")
    return metrics
