"""Critic data with visited-state rows, for a validation experiment without rerunning `synthesize` (issue 32):
data/critic_data's train rows plus the rows `pipeline.critics.visited.visited_rows` makes at the states the
trained planner visits as LID on the first N train episodes (what `synthesize` adds with
synthesis.visited_episodes=N), and its validation rows unchanged. Train a critic on it with
`scripts/critic_sweep.py LABEL quality --data OUT --keep DIR`. Train episodes only: no test row is read.

  python scripts/visited_rows.py N OUT
"""

from __future__ import annotations

import json
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path.cwd()))

import pipeline.orchestration  # noqa: E402,F401  (first: Prefect's settings before Prefect is imported)


def main(n: int, out: Path) -> dict:
    import pandas as pd

    from pipeline.agents.visits import visited_states
    from pipeline.config import load_params
    from pipeline.critics.synthesis import SentenceSimilarity
    from pipeline.critics.visited import visited_rows
    from pipeline.planners.local import LocalPlanner
    from pipeline.tasks.splits import load_split

    p = load_params().synthesis
    episodes = load_split(Path("data/episodes/train.parquet"))[:n]
    planner = LocalPlanner("models/planner", num_beams=max(1, p.beam_candidates))
    t0 = time.time()
    rows = visited_rows(
        episodes,
        planner,
        visit=visited_states,
        max_steps=p.visited_max_steps,
        candidates=max(1, p.beam_candidates),
        seed=p.seed,
        similarity=SentenceSimilarity(),
    )
    seconds = time.time() - t0
    out.mkdir(parents=True, exist_ok=True)
    base = pd.read_parquet("data/critic_data/train.parquet")
    pd.concat([base, rows], ignore_index=True).to_parquet(out / "train.parquet")
    shutil.copy("data/critic_data/validation.parquet", out / "validation.parquet")
    return {
        "episodes": n,
        "seconds": round(seconds, 1),
        "visited_rows": len(rows),
        "feasible": int(rows.feasible.sum()),
        "by_kind": {str(k): int(v) for k, v in rows.kind.value_counts().items()},
    }


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    print(json.dumps(main(int(sys.argv[1]), Path(sys.argv[2]))))
