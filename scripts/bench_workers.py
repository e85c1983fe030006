"""How the evaluation scales with `evaluation.workers`, written to reports/eval_scaling.json.

Runs the methods on the same episodes once per worker count, each into a fresh records folder (so nothing is
resumed), with the committed planner, critics and tuning, and reports episode runs (episodes x methods) per
minute and the speed-up over one worker. Not part of `dvc repro`: it reads the models and `reports/tuning.json`
that the DAG made.

Usage: python scripts/bench_workers.py [--methods ddcg] [--split validation] [--episodes 24] [--workers 1 2]"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pipeline.orchestration  # noqa: E402,F401  (first: Prefect's settings before Prefect is imported)
from pipeline.config import load_params  # noqa: E402
from pipeline.critics.base import CRITIC_DIRS  # noqa: E402
from pipeline.evaluation.flow import episode_rows, make_spec  # noqa: E402
from pipeline.evaluation.runner import run_jobs  # noqa: E402
from pipeline.records import read_records  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", nargs="+", default=["ddcg"])
    ap.add_argument("--split", default="validation", help="a split of data/episodes (never a test split)")
    ap.add_argument("--episodes", type=int, default=24, help="episodes, evenly spaced through the split")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--out", default="reports/eval_scaling.json")
    args = ap.parse_args()

    params = load_params()
    tuning = json.loads(Path("reports/tuning.json").read_text())
    spec = make_spec(
        params,
        "models/planner",
        CRITIC_DIRS,
        tuning["tau"],
        tuning["beta"],
        tuning.get("dgap_threshold"),
        tuning.get("feasibility_threshold"),
    )
    rows = {args.split: episode_rows("data/episodes", args.split, args.episodes)}
    runs = []
    for w in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            jobs = [(m, args.split) for m in args.methods]
            paths = run_jobs(jobs, rows, spec, tmp, task_runner="processes", workers=w)
            wall = time.perf_counter() - t0
            n = sum(len(read_records(paths[j])) for j in jobs)
        runs.append(
            {"workers": w, "episode_runs": n, "wall_s": round(wall, 1), "episode_runs_per_min": round(60 * n / wall, 2)}
        )
        print(runs[-1])
    base = runs[0]["episode_runs_per_min"]
    for r in runs:
        r["speedup_vs_first"] = round(r["episode_runs_per_min"] / base, 2)
    out = {
        "methods": args.methods,
        "episodes": len(rows[args.split]),
        "split": args.split,
        "cpu_count": os.cpu_count(),
        "torch_threads_per_worker": spec.torch_threads,
        "note": "wall time includes starting the worker processes and loading the planner and critics in each",
        "runs": runs,
    }
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
