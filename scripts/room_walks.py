"""Where C_Q and the planner lose at room walks: the states of DDCG's validation records where the expert's next
action walks into a room, split by what the agent could know about that room (issue 32).

Each record is replayed (`pipeline.reports.expert_agreement.replayed_states`); along the way the agent's own
observations say which of the goal's classes it has seen in which room. At a ranked step (the expert's action and
another candidate scored online) whose expert action walks into room R, R is `new` (never entered), `return_seen`
(entered, and a goal-class object was seen there) or `return_unseen`. Per group: states, and how often C_Q's and
the planner's top candidate is as short as the expert's (`expert_agreement.shortest_counts`). Validation only.

  python scripts/room_walks.py --out reports/experiments/cq_label_text/room_walks.json \
      committed=data/records/tuning/tau5.40489_beta4/ddcg/validation.jsonl [name=FILE ...]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path.cwd()))

from pipeline.env.environment import VirtualHomeEnv  # noqa: E402
from pipeline.records import read_records  # noqa: E402
from pipeline.reports.expert_agreement import (  # noqa: E402
    ranking_counts,
    replayed_states,
    scored_candidates,
    shortest_counts,
)
from pipeline.tasks.expert import ExpertError, expert_next_action  # noqa: E402
from pipeline.tasks.splits import load_split  # noqa: E402

GROUPS = ("new", "return_seen", "return_unseen")


def room_walks(records: list[dict], episodes: dict) -> dict:
    env = VirtualHomeEnv()
    out = {g: {"states": 0, "cq_shortest": 0, "planner_shortest": 0} for g in GROUPS}
    for r in records:
        if r.get("split") != "validation":
            raise SystemExit(f"{r.get('episode_id')}: not a validation record; this script reads validation only")
        ep = episodes[r["episode_id"]]
        classes, seen, entered = ep.goal_classes(), {}, set()
        for _, step in replayed_states(ep, r, env):
            obs = env.observe()
            entered.add(obs.room[1])
            seen.setdefault(obs.room[1], set()).update(o.id for o in obs.objects if o.class_name in classes)
            try:
                expert = expert_next_action(ep, env)
            except ExpertError:
                continue
            scored = scored_candidates(step)
            if expert is None or not ranking_counts(step, expert.script(), scored)[0]:
                continue
            counts = shortest_counts(scored, expert.script(), ep, env)
            if not counts["room_walks"]:
                continue
            room = expert.args[0][1]
            group = "new" if room not in entered else "return_seen" if seen.get(room) else "return_unseen"
            out[group]["states"] += 1
            out[group]["cq_shortest"] += counts["cq_shortest"]
            out[group]["planner_shortest"] += counts["planner_shortest"]
    for g in out.values():
        n = g["states"]
        g["cq_shortest_pct"] = round(100 * g["cq_shortest"] / n, 1) if n else None
        g["planner_shortest_pct"] = round(100 * g["planner_shortest"] / n, 1) if n else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="name=records.jsonl")
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    episodes = {e.episode_id: e for e in load_split(Path("data/episodes/validation.parquet"))}
    result = {}
    for item in args.runs:
        name, sep, path = item.partition("=")
        if not sep:
            raise SystemExit(f"{item!r}: expected name=records.jsonl")
        result[name] = room_walks(read_records(path), episodes)
        print(name, json.dumps(result[name]))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
