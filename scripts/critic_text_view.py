"""A shorter state text for the critics, measured on validation (issues 28 and 32, item 3): rewrite the
synthesized critic rows so that the state's "see:" list keeps only the goal's objects (their class is one of the
goal's classes) and what they are in or on, and write them to DIR/{train,validation}.parquet for
`scripts/critic_sweep.py --data DIR`. Everything else in a row (goal, rooms, room, hands, history, the candidate
and its arguments as seen now, labels) is left as it is. Validation only: no test row is read.

The rewrite works on the rendered text (`pipeline.text.render_state`'s "see:" part), so it is an experiment
on the data, not a rendering the agents can use online; the token counts it prints are those of the critics'
tokenizer.

  python scripts/critic_text_view.py DIR [--data data/critic_data] [--episodes data/episodes]
  python scripts/critic_text_view.py --bench OUT.json CRITIC_A DATA_A CRITIC_B DATA_B
      online scoring time (int8, one thread, one call per state as an agent's step makes it, cache cleared)
      of each critic on its own validation rows, A and B interleaved, 3 rounds: the median seconds each
  python scripts/critic_text_view.py --paired OUT.json CRITIC_A DATA_A CRITIC_B DATA_B
      the two critics on the same validation rows (B's the rewritten A's, row for row), paired: C_F per row
      (correct at 0.5), C_Q per state (expert's row ranked first), exact McNemar on the discordant ones
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.text import ACTION_SEP  # noqa: E402

SEE = "see: "
OBJECT = re.compile(r"([A-Za-z0-9_]+)\((\d+)\)(\[[^\]]*\])?")
PLACE = re.compile(r"(?:in|on) [A-Za-z0-9_?]+\((\d+)\)")


def goal_view(state: str, goal_classes: set[str]) -> str:
    """`state` with its "see:" list cut to objects of the goal's classes and the places they are in or on."""
    parts = state.split(" | ")
    idx = [i for i, p in enumerate(parts) if p.startswith(SEE)]
    if len(idx) != 1:
        raise ValueError(f"expected one 'see:' part in the state text, found {len(idx)}: {state[:120]!r}")
    objects = [(m.group(0), m.group(1), m.group(2), m.group(3) or "") for m in OBJECT.finditer(parts[idx[0]])]
    kept = {oid for _, cls, oid, _ in objects if cls in goal_classes}
    places = {p for _, _, oid, tags in objects if oid in kept for p in PLACE.findall(tags)}
    keep = kept | places
    parts[idx[0]] = SEE + " ".join(text for text, _, oid, _ in objects if oid in keep)
    return " | ".join(parts)


def rewrite(text: str, goal_classes: set[str]) -> str:
    state, sep, rest = text.partition(ACTION_SEP)
    if not sep:
        raise ValueError(f"not a critic input (no {ACTION_SEP.strip()!r}): {text[:120]!r}")
    return goal_view(state, goal_classes) + sep + rest


def bench(out: Path, a_critic: Path, a_data: Path, b_critic: Path, b_data: Path, rounds: int = 3) -> dict:
    import statistics
    import time

    import pandas as pd
    import torch

    from pipeline.config import load_params
    from pipeline.critics.scorer import load_critic_from_params

    torch.set_num_threads(1)
    scoring = load_params().critics.scoring
    runs = {}
    for name, critic_dir, data in (("a", a_critic, a_data), ("b", b_critic, b_data)):
        critic = load_critic_from_params(critic_dir, scoring)
        texts = pd.read_parquet(data / "validation.parquet")["text"].tolist()
        by_state: dict[str, list[str]] = {}
        for t in texts:
            by_state.setdefault(t.partition(ACTION_SEP)[0], []).append(t)
        fn = critic.p_feasible if hasattr(critic, "p_feasible") else critic.score
        runs[name] = {
            "critic": str(critic_dir),
            "data": str(data),
            "fn": fn,
            "clear": critic.clear_cache,
            "steps": list(by_state.values()),
            "seconds": [],
        }
    for _ in range(rounds):
        for r in runs.values():
            r["clear"]()
            t0 = time.perf_counter()
            for step in r["steps"]:
                r["fn"](step)
            r["seconds"].append(time.perf_counter() - t0)
    result = {
        name: {
            "critic": r["critic"],
            "data": r["data"],
            "states": len(r["steps"]),
            "texts": sum(map(len, r["steps"])),
            "seconds": [round(x, 2) for x in r["seconds"]],
            "median_s": round(statistics.median(r["seconds"]), 2),
        }
        for name, r in runs.items()
    }
    result["speedup_b_over_a"] = round(result["a"]["median_s"] / result["b"]["median_s"], 2)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return result


def paired(out: Path, a_critic: Path, a_data: Path, b_critic: Path, b_data: Path) -> dict:
    import numpy as np
    import pandas as pd

    from pipeline.config import load_params
    from pipeline.critics.evaluation import expert_top1, state_groups
    from pipeline.critics.scorer import load_critic_from_params
    from pipeline.critics.training import critic_rows
    from pipeline.reports.stats import mcnemar_exact

    scoring = load_params().critics.scoring
    critics = [load_critic_from_params(d, scoring) for d in (a_critic, b_critic)]
    kind = "feasibility" if hasattr(critics[0], "p_feasible") else "quality"
    frames = [pd.read_parquet(d / "validation.parquet") for d in (a_data, b_data)]
    if not frames[0].drop(columns="text").equals(frames[1].drop(columns="text")):
        raise SystemExit(f"{b_data} is not {a_data} rewritten row for row: only the text may differ")
    frames = [critic_rows(f, kind).reset_index(drop=True) for f in frames]  # C_Q: the feasible rows, as evaluated
    groups = state_groups(frames[0])  # A's states: two full states may share one shortened text
    outcomes = []
    for critic, df in zip(critics, frames):
        if kind == "feasibility":
            outcomes.append((critic.p_feasible(df["text"].tolist()) >= 0.5) == df["feasible"].to_numpy().astype(bool))
        else:
            scores = np.asarray(critic.score(df["text"].tolist()))
            per_state = [expert_top1(df.iloc[idx], scores[idx]) for idx in groups]
            outcomes.append(np.array([top1 == 1.0 for top1, ranked in per_state if ranked]))
    a, b = outcomes
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    result = {
        "kind": kind,
        "unit": "row" if kind == "feasibility" else "state",
        "n": len(a),
        "a": {"critic": str(a_critic), "data": str(a_data), "correct": int(a.sum())},
        "b": {"critic": str(b_critic), "data": str(b_data), "correct": int(b.sum())},
        "only_a": only_a,
        "only_b": only_b,
        "mcnemar_p": mcnemar_exact(only_a, only_b),
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return result


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] in ("--bench", "--paired"):
        if len(sys.argv) != 7:
            raise SystemExit(f"usage: critic_text_view.py {sys.argv[1]} OUT.json CRITIC_A DATA_A CRITIC_B DATA_B")
        (bench if sys.argv[1] == "--bench" else paired)(*map(Path, sys.argv[2:7]))
        return
    import numpy as np
    import pandas as pd
    from transformers import AutoTokenizer

    from pipeline.config import load_params
    from pipeline.critics.network import resolve_backbone
    from pipeline.tasks.splits import load_split

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--data", type=Path, default=Path("data/critic_data"))
    ap.add_argument("--episodes", type=Path, default=Path("data/episodes"))
    ap.add_argument("--tokenizer", help="a tokenizer's directory (default: C_Q's backbone in params.yaml)")
    args = ap.parse_args()

    tok = AutoTokenizer.from_pretrained(
        args.tokenizer or resolve_backbone(load_params("params.yaml").critics.train_params("quality").backbone)
    )
    args.out.mkdir(parents=True, exist_ok=True)
    stats = {}
    for split in ("train", "validation"):
        classes = {ep.episode_id: ep.goal_classes() for ep in load_split(args.episodes / f"{split}.parquet")}
        df = pd.read_parquet(args.data / f"{split}.parquet")
        missing = sorted(set(df["episode_id"]) - set(classes))
        if missing:
            raise SystemExit(f"{split}: {len(missing)} rows' episodes are not in {args.episodes}: {missing[:3]}")
        new = df.copy()
        new["text"] = [rewrite(t, classes[e]) for t, e in zip(df["text"], df["episode_id"])]
        new.to_parquet(args.out / f"{split}.parquet", index=False)
        states = {
            name: col.str.partition(ACTION_SEP)[0].drop_duplicates().tolist()
            for name, col in (("before", df["text"]), ("after", new["text"]))
        }
        lengths = {k: [len(ids) for ids in tok(v)["input_ids"]] for k, v in states.items()}
        stats[split] = {
            "rows": len(df),
            "states": len(states["before"]),
            **{
                f"state_tokens_{k}": {"mean": round(float(np.mean(v)), 1), "p90": float(np.percentile(v, 90))}
                for k, v in lengths.items()
            },
        }
        print(split, stats[split])
    (args.out / "view_stats.json").write_text(json.dumps(stats, indent=2) + "\n")


if __name__ == "__main__":
    main()
