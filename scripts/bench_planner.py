"""Local planner speed: proposals/s single (greedy, beam) and batched, written to reports/planner_speed.json.

Usage: python scripts/bench_planner.py [--model models/planner] [--episodes data/episodes/validation.parquet]"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torch  # noqa: E402

from pipeline.planners.base import PlannerContext  # noqa: E402
from pipeline.planners.local import LocalPlanner  # noqa: E402
from pipeline.tasks.replay import expert_steps  # noqa: E402
from pipeline.tasks.splits import load_split  # noqa: E402


def contexts(path: str, n: int) -> list[PlannerContext]:
    out = []
    for ep in load_split(path):
        for step in expert_steps(ep, include_final=False):
            out.append(PlannerContext(ep.goal, ep.goal_text, step.observation, step.history, [], ep.goal_classes()))
            if len(out) >= n:
                return out
    return out


def rate(fn, items) -> float:
    start = time.perf_counter()
    fn(items)
    return len(items) / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", default="models/planner")
    ap.add_argument("--episodes", default="data/episodes/validation.parquet")
    ap.add_argument("--n", type=int, default=64)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="reports/planner_speed.json")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ctxs = contexts(args.episodes, args.n)
    fresh = lambda: LocalPlanner(args.model, num_beams=4)  # noqa: E731  (new planner: no cached beams)
    p1, p4, pb = fresh(), fresh(), fresh()
    out = {
        "torch_threads": args.threads, "contexts": len(ctxs),
        "greedy_single_per_s": round(rate(lambda cs: [p1.propose_batch([c]) for c in cs], ctxs), 1),
        "beam4_single_per_s": round(rate(lambda cs: [p4.propose(c, 4) for c in cs], ctxs), 1),
        "greedy_batched16_per_s": round(rate(lambda cs: [pb.propose_batch(cs[i:i + 16]) for i in range(0, len(cs), 16)], ctxs), 1),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
