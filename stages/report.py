"""DVC stage: Tables 2 and 3, plots and metrics from the per-episode records (outs: reports/table{2,3}, plots)."""

import json
from pathlib import Path

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.records import read_records, records_path  # noqa: E402
from pipeline.reports.flow import report_flow  # noqa: E402
from pipeline.tasks.generator import TEST_SPLITS  # noqa: E402


def provenance(p) -> str:
    planner = p.planner.backend.type
    if planner == "local":
        meta = json.loads(Path(paths.PLANNER_META).read_text())
        size = f"{meta['parameters'] / 1e6:.1f}M parameters, {meta['train_examples']} expert steps"
        planner = f"local GPT-2 trained here ({size})"
    else:
        planner = f"{planner}: {p.planner.backend.model}"
    counts = []
    for s in TEST_SPLITS:
        counts.append(f"{s} {len(read_records(records_path(paths.MAIN_RECORDS, 'ddcg', s)))}")
    ev = p.evaluation
    limit = f"step limit {ev.max_steps}" + (
        ""
        if ev.steps_per_expert_step is None
        else f", or {ev.steps_per_expert_step:g}x the expert plan where that is more"
    )
    return (
        f"Ours: planner {planner}; critic backbone {p.critics.feasibility.backbone} "
        f"(C_F, C_Q, DGAP); episodes per split: {', '.join(counts)}; {limit}."
    )


if __name__ == "__main__":
    run_stage(
        "report",
        lambda p: report_flow(
            [paths.MAIN_RECORDS, paths.ABLATION_RECORDS],
            provenance(p),
            paths.TUNING,
            paths.SR_VS_TAU,
            paths.REPORTS,
            episodes_dirs=[paths.EPISODES, paths.TEST_EPISODES],
            workers=p.evaluation.workers,
        ),
    )
