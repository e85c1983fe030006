"""How the evaluation scales with `evaluation.workers`, written to reports/eval_scaling.json.

Runs the methods on the same episodes once per worker count, each into a fresh records folder (so nothing is
resumed), with the committed planner, critics and tuning, and reports episode runs (episodes x methods) per
minute and the speed-up over one worker. Not part of `dvc repro`: it reads the models and `reports/tuning.json`
that the DAG made.

Where the time of a run goes: the work units (chunks of `--chunk-size` episodes) bound the speed-up by
units / ceil(units / workers) (`ideal_speedup`), and the CPU seconds of the flow's own process, of the Prefect
API server it starts and of the worker processes are recorded beside the wall time (psutil).

Usage: python scripts/bench_workers.py [--methods ddcg] [--split validation] [--episodes 24] [--workers 1 2]
       [--chunk-size 4] [--no-critics]  (methods without critics: lid, lid_checked, inner_monologue)"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import psutil  # noqa: E402

import pipeline.orchestration  # noqa: E402,F401  (first: Prefect's settings before Prefect is imported)
from pipeline.config import load_params  # noqa: E402
from pipeline.critics.base import critic_dirs  # noqa: E402
from pipeline.evaluation.flow import episode_rows, spec_from_tuning  # noqa: E402
from pipeline.evaluation.runner import run_jobs  # noqa: E402
from pipeline.records import read_records  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--methods", nargs="+", default=["ddcg"])
    ap.add_argument("--split", default="validation", help="a split of data/episodes (never a test split)")
    ap.add_argument("--episodes", type=int, default=24, help="episodes, evenly spaced through the split")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--chunk-size", type=int, default=4, help="episodes per work unit (the stages use 4)")
    ap.add_argument("--no-critics", action="store_true", help="load no critic (for methods that use none)")
    ap.add_argument("--out", default="reports/eval_scaling.json")
    args = ap.parse_args()

    params = load_params()
    tuning = json.loads(Path("reports/tuning.json").read_text())
    spec = spec_from_tuning(params, "models/planner", {} if args.no_critics else critic_dirs(tune=True), tuning)
    rows = {args.split: episode_rows("data/episodes", args.split, args.episodes)}
    runs = []
    units = math.ceil(len(rows[args.split]) / args.chunk_size)
    me = psutil.Process()
    for w in args.workers:
        with tempfile.TemporaryDirectory() as tmp:
            before, t0 = me.cpu_times(), time.perf_counter()
            jobs = [(m, args.split) for m in args.methods]
            paths = run_jobs(jobs, rows, spec, tmp, chunk_size=args.chunk_size, task_runner="processes", workers=w)
            wall = time.perf_counter() - t0
            after = me.cpu_times()
            server = sum(
                sum(c.cpu_times()[:2]) for c in me.children(recursive=True) if "uvicorn" in " ".join(c.cmdline())
            )
            n = sum(len(read_records(paths[j])) for j in jobs)
        runs.append(
            {
                "workers": w,
                "episode_runs": n,
                "wall_s": round(wall, 1),
                "episode_runs_per_min": round(60 * n / wall, 2),
                "ideal_speedup": round(units / math.ceil(units / w), 2),
                "flow_process_cpu_s": round(after.user + after.system - before.user - before.system, 1),
                "workers_cpu_s": round(
                    after.children_user + after.children_system - before.children_user - before.children_system, 1
                ),
                "prefect_server_cpu_s_so_far": round(server, 1),
            }
        )
        print(runs[-1])
    base = runs[0]["episode_runs_per_min"]
    for r in runs:
        r["speedup_vs_first"] = round(r["episode_runs_per_min"] / base, 2)
    out = {
        "methods": args.methods,
        "episodes": len(rows[args.split]),
        "chunk_size": args.chunk_size,
        "work_units": units,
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
