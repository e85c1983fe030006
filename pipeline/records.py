"""Per-episode records on disk, the one format that evaluation writes and reports read.

A records dir holds `<root>/<method>/<split>.jsonl`: one JSON object per finished episode (keys sorted),
appended as episodes finish, so a line cut off by a kill is possible and is dropped on read.
"""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path

# proposal verdicts of candidates an agent never looked at: not among the step's `candidates_considered`
NOT_CONSIDERED = frozenset({"unused", "over_budget", "random_walk"})


def records_path(root: str | Path, method: str, split: str) -> Path:
    return Path(root) / method / f"{split}.jsonl"


def read_records(path: str | Path) -> list[dict]:
    """Finished records; a line cut off by a kill is dropped (and redone)."""
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def append_records(path: str | Path, recs: list[dict]) -> None:
    with open(path, "a") as f:
        for r in recs:
            f.write(json.dumps(r, sort_keys=True) + "\n")


def write_records(path: str | Path, recs: list[dict]) -> None:
    """Replace the file atomically, so a kill leaves the old file or the new one, never half of it."""
    path = Path(path)
    tmp = path.with_suffix(".tmp")
    tmp.write_text("".join(json.dumps(r, sort_keys=True) + "\n" for r in recs))
    os.replace(tmp, path)


def read_records_dir(root: str | Path) -> dict[tuple[str, str], list[dict]]:
    """(method, split) -> records, for every records file under `root`."""
    return {(p.parent.name, p.stem): read_records(p) for p in sorted(Path(root).glob("*/*.jsonl"))}


def summarize(records: list[dict]) -> dict:
    """SR, both Exec definitions, and the per-episode costs of one method on one split."""
    n = len(records)
    if n == 0:
        return {"episodes": 0}
    sent = sum(r["n_sent"] for r in records)
    failures: Counter = Counter()
    for r in records:
        failures.update(r.get("failures_by_error_type", {}))
    mean = lambda k: sum(r.get(k, 0) for r in records) / n  # noqa: E731
    asked = sum(sum(r.get("goal_counts", [])) for r in records)
    steps = sum(r.get("steps", 0) for r in records)
    per_step = lambda k: sum(r.get(k, 0) for r in records) / steps if steps else None  # noqa: E731
    return {
        "episodes": n,
        "sr": 100.0 * sum(bool(r["success"]) for r in records) / n,
        "exec_step": 100.0 * sum(r["n_executed"] for r in records) / sent if sent else None,
        "exec_episode": 100.0 * sum(not r["any_failure"] for r in records) / n,
        # goal-condition recall: share of the goals' object placements/states reached (partial credit; SR's tie-break)
        "goal_progress": 100.0 * sum(sum(r.get("goal_progress", [])) for r in records) / asked if asked else None,
        "mean_steps": mean("steps"),
        "actions_sent": mean("n_sent"),
        "planner_calls": mean("planner_calls"),
        "tokens": mean("tokens_in") + mean("tokens_out"),
        "critic_calls": mean("critic_calls"),
        "rejected_cf": mean("rejected_cf"),
        "rejected_cq": mean("rejected_cq"),
        "fallbacks": mean("fallbacks"),
        "candidates_per_step": per_step("candidates_considered"),
        "planner_calls_per_step": per_step("planner_calls"),
        "critic_texts_per_step": per_step("critic_texts"),
        "stops_dropped": mean("stops_dropped"),
        "planner_errors": mean("planner_errors"),
        "agent_errors": mean("agent_errors"),
        "wall_seconds": mean("wall_seconds"),
        "failures_by_error_type": dict(sorted(failures.items())),
    }
