"""Does C_Q add to the planner's own order? Eq. 3's ranking on the states DDCG visited, for a grid of beta.

From DDCG's validation records (the `tune` stage's, or any records folder), each step's state is rebuilt by
replaying the record (`pipeline.reports.expert_agreement.replayed_states`) and the expert plans its next action
from there. At every step where the expert's action and at least one other candidate got a C_Q score online
(int8 when the scoring quantizes, as the records hold it), each candidate is ranked by Eq. 3's log-weight,
log pi_llm(a) + C_Q(a) / beta: beta -> 0 is C_Q's order alone, beta -> inf the planner's. The share of those
states where the expert's action ranks strictly first is written per beta. Validation only: refuses a test split.

  python scripts/eq3_ranking.py data/records/tuning/tau6.70294_beta2/ddcg/validation.jsonl \
      --out reports/experiments/critic_training/eq3_ranking.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.env.environment import VirtualHomeEnv  # noqa: E402
from pipeline.records import read_records  # noqa: E402
from pipeline.reports.expert_agreement import replayed_states, scored_candidates  # noqa: E402
from pipeline.tasks.expert import ExpertError, Unsolvable, expert_next_action  # noqa: E402
from pipeline.tasks.splits import load_split  # noqa: E402

BETAS = (0.0, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, math.inf)


def eq3_first(scored: dict[str, tuple[float, float]], expert: str, beta: float) -> bool:
    """Whether `expert` ranks strictly first by log pi + q / beta (beta 0: q alone, ties by log pi; inf: log pi)."""

    def key(v):
        q, lp = v
        if beta == 0:
            return (q, lp)
        if math.isinf(beta):
            return (lp, q)
        return (lp + q / beta, 0.0)

    mine = key(scored[expert])
    return all(mine > key(v) for a, v in scored.items() if a != expert)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records", help="a DDCG records file (jsonl) of the validation split")
    ap.add_argument("--episodes", default="data/episodes/validation.parquet")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    records = read_records(args.records)
    if any(r.get("split") != "validation" for r in records):
        sys.exit("eq3_ranking reads validation records only")
    episodes = {e.episode_id: e for e in load_split(args.episodes)}
    env = VirtualHomeEnv()
    hits = dict.fromkeys(BETAS, 0)
    ranked = 0
    for r in records:
        ep = episodes[r["episode_id"]]
        for _, step in replayed_states(ep, r, env):
            scored = scored_candidates(step)
            if len(scored) < 2:
                continue
            try:
                a = expert_next_action(ep, env)
            except (Unsolvable, ExpertError):
                continue
            if a is None or a.script() not in scored:
                continue
            ranked += 1
            for b in BETAS:
                hits[b] += eq3_first(scored, a.script(), b)
    label = lambda b: "inf (the planner's order)" if math.isinf(b) else ("0 (C_Q's order)" if b == 0 else str(b))  # noqa: E731
    out = {
        "records": args.records,
        "episodes": len(records),
        "ranked_states": ranked,
        "definition": "states where the expert's next action and another candidate got a C_Q score online; per beta, "
        "100 * states where the expert's action ranks strictly first by log pi_llm + C_Q / beta",
        "expert_first_pct_by_beta": {label(b): round(100.0 * hits[b] / ranked, 1) if ranked else None for b in BETAS},
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
