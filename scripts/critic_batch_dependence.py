"""Does a critic's score for one text depend on what else is scored with it? (issue 28, item 2.)

Online, a critic scores the uncached candidates of a step in packs (one per state) and batches of packs, and
caches each score by its text; a later step, another method or another tuning setting then reads the cached
score. If a score depends on its batch, the cache makes results depend on which job computed it first.

For the first N validation states of the synthesized critic rows, each critic scores every state's texts three
ways: the state's texts alone (one call per state, as a step makes it); all N states' texts in one call
(batched with other states); and each state's texts without its last one (a pack with one candidate fewer).
Each way starts from an empty cache. Reported per critic, for three scorers: int8 with per-token activation
scales (`pipeline.critics.quantization`, online now), int8 with one activation scale per forward pass
(torch's dynamic quantisation, online before) and fp32: the largest and the median absolute difference
from "alone", and how many decisions change (C_F: p >= the tuned feasibility threshold; C_Q: score >= the
tuned tau; DGAP: score >= its tuned threshold; and which row of a state ranks first). Validation only.

  python scripts/critic_batch_dependence.py [--states 60] [--out reports/critic_batch_dependence.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import pipeline.orchestration  # noqa: E402,F401  (first: the stages' environment, AVX2 code paths included)
import torch  # noqa: E402
from pipeline.config import load_params  # noqa: E402
from pipeline.critics.base import CRITICS  # noqa: E402
from pipeline.critics.evaluation import state_groups  # noqa: E402
from pipeline.critics.scorer import load_critic  # noqa: E402
from pipeline.critics.training import critic_rows  # noqa: E402

SCORERS = ("int8_per_token", "int8_per_batch", "fp32")


def load_scorer(path, mode: str, batch_size: int):
    critic = load_critic(path, batch_size=batch_size, quantize=mode == "int8_per_token", cache_size=100_000)
    if mode == "int8_per_batch":  # what scorer.py did before pipeline.critics.quantization
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch.ao.quantization's deprecation notice
            critic.model = torch.ao.quantization.quantize_dynamic(critic.model, {torch.nn.Linear}, dtype=torch.qint8)
    return critic


def scores(critic, texts: list[str]) -> np.ndarray:
    critic.clear_cache()
    fn = critic.p_feasible if hasattr(critic, "p_feasible") else critic.score
    return np.asarray(fn(texts), dtype=np.float64)


def measure(critic, groups: list[list[str]], threshold: float | None) -> dict:
    alone = [scores(critic, g) for g in groups]
    together = np.split(scores(critic, [t for g in groups for t in g]), np.cumsum([len(g) for g in groups])[:-1])
    fewer = [scores(critic, g[:-1]) for g in groups]
    out = {}
    for name, other in (("batched_with_other_states", together), ("pack_without_last_row", fewer)):
        diffs = np.concatenate([np.abs(a[: len(o)] - o) for a, o in zip(alone, other)])
        row = {"rows": int(diffs.size), "max_abs_diff": float(diffs.max()), "median_abs_diff": float(np.median(diffs))}
        if threshold is not None:
            row["threshold"] = threshold
            row["threshold_decisions_changed"] = int(
                sum(((a[: len(o)] >= threshold) != (o >= threshold)).sum() for a, o in zip(alone, other))
            )
        if name == "batched_with_other_states":
            row["top1_changed_states"] = int(sum(int(np.argmax(a) != np.argmax(o)) for a, o in zip(alone, other)))
        out[name] = row
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="data/critic_data/validation.parquet")
    ap.add_argument("--tuning", default="reports/tuning.json")
    ap.add_argument("--states", type=int, default=60)
    ap.add_argument("--out", default="reports/critic_batch_dependence.json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    params = load_params()
    tuning = json.loads(Path(args.tuning).read_text())
    thresholds = {
        "feasibility": tuning["feasibility_threshold"],
        "quality": tuning["tau"],
        "dgap": tuning["dgap_threshold"],
    }
    df = pd.read_parquet(args.data)
    report = {"data": args.data, "states": args.states, "batch_size": params.critics.scoring.batch_size, "critics": {}}
    for spec in CRITICS.values():
        rows = critic_rows(df, spec.kind).reset_index(drop=True)
        groups = [rows["text"].iloc[ix].tolist() for ix in state_groups(rows) if len(ix) >= 2][: args.states]
        report["critics"][spec.name] = {
            mode: measure(
                load_scorer(spec.model_dir, mode, params.critics.scoring.batch_size), groups, thresholds.get(spec.kind)
            )
            for mode in SCORERS
        }
        print(spec.name, json.dumps(report["critics"][spec.name]), flush=True)
    Path(args.out).write_text(json.dumps(report, indent=2) + "\n")


if __name__ == "__main__":
    main()
