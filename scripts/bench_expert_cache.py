"""The oracle rows with and without the memoised expert (`pipeline.critics.expert_cache`), in one process, on the
same validation episodes: seconds, the cache's hits and misses, and whether every record is the same.

Each mode starts from freshly loaded models (empty planner and critic caches), so only the expert's memo differs.
Needs the models of a `dvc repro` (planner, C_F, C_Q) and reports/tuning.json; reads validation episodes only.

Usage: python scripts/bench_expert_cache.py [--episodes 10] [--out reports/expert_cache_speed.json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path.cwd()))

import pipeline.orchestration  # noqa: E402,F401  (first: Prefect's settings before Prefect is imported)

METHODS = ["ddcg_oracle", "ddcg_oracle_cq"]  # the two rows whose C_Q is the oracle: they plan with the expert
RUN_FACTS = ("run_key",)  # facts of the run, not of what the agent did (and every "*_seconds" timing)


def _comparable(records: list[dict]) -> list[dict]:
    def strip(x):
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k not in RUN_FACTS and not k.endswith("_seconds")}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    return [strip(r) for r in records]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--out", default="reports/expert_cache_speed.json")
    args = ap.parse_args()

    from pipeline.config import load_params
    from pipeline.critics import expert_cache
    from pipeline.critics.base import critic_dirs
    from pipeline.evaluation import runner
    from pipeline.evaluation.flow import episode_rows, spec_from_tuning
    from pipeline.tasks.expert import expert_plan_from

    params = load_params()
    tuning = json.loads(Path("reports/tuning.json").read_text())
    spec = spec_from_tuning(params, "models/planner", critic_dirs(["feasibility", "quality"]), tuning)
    rows = episode_rows("data/episodes", "validation", args.episodes)
    import pipeline.critics.oracle as oracle

    result = {"episodes": len(rows), "methods": METHODS, "modes": {}}
    records = {}
    for mode in ("no_cache", "cache"):
        runner._COMPONENTS.clear()  # fresh models: empty planner and critic caches in both modes
        cache = expert_cache.ExpertPlanCache()
        if mode == "no_cache":
            cache.plan_from = expert_plan_from  # every lookup plans again
        oracle.PLANS = cache  # the name the oracle plans through
        runner.components(spec)  # model loading is not timed
        start = time.perf_counter()
        out = runner.run_methods(spec, METHODS, rows)
        seconds = time.perf_counter() - start
        records[mode] = {m: _comparable(recs) for m, recs in out}
        result["modes"][mode] = {"seconds": round(seconds, 1), "hits": cache.hits, "misses": cache.misses}
        print(mode, result["modes"][mode], flush=True)
    on, off = result["modes"]["cache"], result["modes"]["no_cache"]
    result["speedup"] = round(off["seconds"] / on["seconds"], 2)
    result["hit_rate"] = round(on["hits"] / max(1, on["hits"] + on["misses"]), 3)
    result["records_identical"] = records["cache"] == records["no_cache"]
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
