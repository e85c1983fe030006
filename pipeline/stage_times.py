"""Stage wall times from reports/timings/*.json, in DAG order: the whole pipeline and a fresh test draw."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

# The stages `dvc exp run -S episodes.test_seed=<n>` reruns: everything downstream of the test episodes.
FRESH_DRAW_STAGES = ("build_test_episodes", "synthesize_test", "evaluate_critics", "evaluate", "report")


def stage_times(timings_dir: str | Path, order: list[str]) -> pd.DataFrame:
    """One row per stage of `order` (dvc.yaml's order): its minutes and whether a fresh draw reruns it."""
    timings_dir = Path(timings_dir)
    missing = [s for s in order if not (timings_dir / f"{s}.json").is_file()]
    if missing:
        raise FileNotFoundError(f"{timings_dir}: no timing for stage(s) {', '.join(missing)}; run them first")
    rows = []
    for stage in order:
        record = json.loads((timings_dir / f"{stage}.json").read_text())
        if record.get("stage") != stage:
            raise ValueError(f"{timings_dir / f'{stage}.json'} times stage {record.get('stage')!r}, not {stage!r}")
        rows.append({"stage": stage, "minutes": record["wall_seconds"] / 60, "fresh_draw": stage in FRESH_DRAW_STAGES})
    return pd.DataFrame(rows)


def markdown(times: pd.DataFrame) -> str:
    """The table, its sum and the fresh draw's share of it."""
    lines = ["| stage | minutes | rerun by a fresh test draw |", "|---|---|---|"]
    lines += [f"| {r.stage} | {r.minutes:.1f} | {'yes' if r.fresh_draw else ''} |" for r in times.itertuples()]
    total, draw = times["minutes"].sum(), times.loc[times["fresh_draw"], "minutes"].sum()
    lines += [
        f"| **all stages** | **{total:.1f}** | |",
        f"| **a fresh test draw** | **{draw:.1f}** | |",
        "",
        "Each stage's wall time inside its script (`pipeline.orchestration.run_stage`): without the Python and",
        "library imports of each stage's process, nor DVC's own hashing between stages.",
    ]
    return "\n".join(lines) + "\n"
