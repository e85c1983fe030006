"""The episode stages' flows into a test folder: `episodes/` (train, validation) and `test_episodes/`.
They need a Prefect server: the `prefect` fixture (tests/tasks/conftest.py)."""

import json
from pathlib import Path

from pipeline.tasks.flow import build_episodes_flow, build_test_episodes_flow


def build_both(params, out: Path, metrics_path: Path | None = None) -> dict:
    """Runs the two stages as DVC does; returns the metrics of both, merged per split (each stage writes its own)."""
    out = Path(out)
    metrics_path = Path(metrics_path or out / "episodes_metrics.json")
    test_metrics_path = metrics_path.with_name("test_metrics.json")
    build_episodes_flow(params, out / "episodes", metrics_path)
    build_test_episodes_flow(params, out / "episodes", out / "test_episodes", test_metrics_path)
    a, b = json.loads(metrics_path.read_text()), json.loads(test_metrics_path.read_text())
    merged = {**a, "episodes_per_split": {**a["episodes_per_split"], **b["episodes_per_split"]}}
    merged["episodes_per_apartment"] = {**a["episodes_per_apartment"], **b["episodes_per_apartment"]}
    replayed = a["expert_plans_replayed"] + b["expert_plans_replayed"]
    merged["expert_plans_replayed"] = replayed
    merged["expert_success_rate"] = (a["expert_success_rate"] + b["expert_success_rate"]) / 2
    merged["plan_length"] = {**b["plan_length"], **a["plan_length"]}
    merged["test_metrics"] = b
    return merged


def dirs(out: Path) -> tuple[Path, Path]:
    return (Path(out) / "episodes", Path(out) / "test_episodes")
