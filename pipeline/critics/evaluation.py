"""Held-out quality of the critics (issue 5, deliverable 3), with the repo's `evaluate` metric modules.

Per split (validation and each test split's synthesized rows):
  C_F   accuracy, F1 (feasible = positive), AUROC of P(feasible), on every row, and accuracy per perturbation
  C_Q   on the feasible rows (the rows it is trained for), grouped into states by the text before ACTION_SEP
        (one step's candidates share it since CRITIC_RENDERING_VERSION "+candidate-now-v5"):
        `expert_top1`: share of states (one expert row and another row) where the expert row scores highest,
          ties counting against it (`states_ranked` of them), the choice C_Q makes online;
        `spearman_within_state`: mean over states with >= 3 rows and non-constant labels of Spearman's rho
          between labels and scores inside the state, a state with constant scores counting 0
          (`states_spearman` of them);
        `spearman`: global Spearman over all rows; `mse`;
        `mean_by_kind`: per `kind` (expert, suboptimal, ...) the mean score, the mean label and n
  DGAP  the same on every row (its single score covers both)
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.critics.base import CRITICS, CriticSpec
from pipeline.critics.metric_modules import feasibility_metrics, load_metric, regression_metrics
from pipeline.critics.training import check_frame
from pipeline.critics.scorer import load_critic
from pipeline.text import ACTION_SEP

# Target from issue 5: C_F accuracy >= 0.97 on Novel Scenes and Novel Tasks, C_Q Spearman >= 0.8.
TARGETS = {"cf_accuracy": 0.97, "cq_spearman": 0.8}


def _per_group_accuracy(df: pd.DataFrame, pred: np.ndarray, column: str) -> dict:
    accuracy = load_metric("accuracy")
    out = {}
    for key, idx in df.groupby(df[column].astype(str)).indices.items():
        name = key or "none"
        out[name] = {
            "accuracy": accuracy.compute(predictions=pred[idx], references=df["feasible"].to_numpy()[idx])["accuracy"],
            "n": int(len(idx)),
        }
    return out


def evaluate_feasibility(critic, df: pd.DataFrame, threshold: float = 0.5) -> dict:
    p = critic.p_feasible(df["text"].tolist())
    res = feasibility_metrics(df["feasible"].to_numpy(), p, threshold)
    pred = (p >= threshold).astype(np.int64)
    # Non-negatives have an empty perturbation; name those rows by their kind (expert / suboptimal's source).
    group = np.where(df["perturbation"].astype(str) == "", df["kind"].astype(str), df["perturbation"].astype(str))
    res["accuracy_by_perturbation"] = _per_group_accuracy(df.assign(_group=group), pred, "_group")
    res["accuracy_by_kind"] = _per_group_accuracy(df, pred, "kind")
    return res


def state_groups(df: pd.DataFrame) -> list[np.ndarray]:
    """Row positions of each state (same text before ACTION_SEP), in first-seen order."""
    state = df["text"].str.partition(ACTION_SEP)[0].to_numpy()
    return list(pd.Series(range(len(df))).groupby(state, sort=False).indices.values())


def expert_top1(df: pd.DataFrame, scores: np.ndarray) -> tuple[float | None, int]:
    """Share of states with one expert row and another row where the expert row scores highest (ties count
    against it), and how many such states there are."""
    expert = (df["kind"] == "expert").to_numpy()
    hits = []
    for idx in state_groups(df):
        e = idx[expert[idx]]
        if len(e) == 1 and len(idx) > 1:
            hits.append(float(scores[e[0]] > scores[idx[idx != e[0]]].max()))
    return (float(np.mean(hits)) if hits else None), len(hits)


def spearman_within_state(df: pd.DataFrame, scores: np.ndarray, min_rows: int = 3) -> tuple[float | None, int]:
    """Mean Spearman's rho between `score` and `scores` inside each state with >= min_rows rows and
    non-constant labels (a state with constant scores counts 0), and how many such states there are."""
    from scipy.stats import spearmanr

    labels = df["score"].to_numpy(np.float64)
    rhos = []
    for idx in state_groups(df):
        if len(idx) < min_rows or np.ptp(labels[idx]) == 0:
            continue
        rhos.append(0.0 if np.ptp(scores[idx]) == 0 else float(spearmanr(labels[idx], scores[idx]).statistic))
    return (float(np.mean(rhos)) if rhos else None), len(rhos)


def mean_by_kind(df: pd.DataFrame, scores: np.ndarray) -> dict:
    """Per `kind`: mean predicted score, mean label and rows."""
    out = {}
    for kind, idx in df.groupby(df["kind"].astype(str), sort=True).indices.items():
        out[kind] = {
            "pred": float(scores[idx].mean()),
            "label": float(df["score"].to_numpy(np.float64)[idx].mean()),
            "n": int(len(idx)),
        }
    return out


def evaluate_regressor(critic, df: pd.DataFrame) -> dict:
    if len(df) == 0:
        return {"mse": None, "spearman": None, "n": 0}
    df = df.reset_index(drop=True)
    scores = np.asarray(critic.score(df["text"].tolist()), dtype=np.float64)
    if scores.shape != (len(df),):
        raise ValueError(f"{critic!r}: {scores.shape} scores for {len(df)} rows")
    res = regression_metrics(df["score"].to_numpy(np.float64), scores)
    res["expert_top1"], res["states_ranked"] = expert_top1(df, scores)
    res["spearman_within_state"], res["states_spearman"] = spearman_within_state(df, scores)
    res["mean_by_kind"] = mean_by_kind(df, scores)
    return res


def evaluate_critics(
    model_dirs: dict[str, str | Path | None],
    data_by_split: dict[str, pd.DataFrame],
    *,
    threshold: float = 0.5,
    quantize: bool = False,
    batch_size: int = 64,
    load: Callable[[str | Path], object] | None = None,
) -> dict:
    """Metrics of each critic of `model_dirs` ({name of pipeline.critics.base.CRITICS: its directory}, a None
    directory is skipped) on each split, under the critic's `short` name; JSON-able (None for undefined).
    A critic is scored on its `rows`; one trained on every row is also scored on the feasible rows alone
    (`feasible_rows`).
    `load` turns a critic directory into its scorer (default: `load_critic` with `batch_size`, `quantize`)."""
    load = load or (lambda p: load_critic(p, batch_size=batch_size, quantize=quantize))
    unknown = sorted(set(model_dirs) - set(CRITICS))
    if unknown:
        raise ValueError(f"unknown critic(s) {unknown}; known: {list(CRITICS)}")
    specs = [s for n, s in CRITICS.items() if model_dirs.get(n) is not None]
    critics = {s.short: load(model_dirs[s.name]) for s in specs}
    for s in specs:
        found = critics[s.short]
        if found.kind != s.kind:
            raise ValueError(f"{found.path}: expected a {s.kind} critic, found kind {found.kind!r}")
    report: dict = {
        "splits": {},
        "threshold": threshold,
        "critics": {
            n: {
                "path": str(c.path),
                "backbone": c.meta.get("backbone"),
                "num_layers": c.meta.get("num_layers"),
                "train_rows": c.meta.get("train_rows"),
            }
            for n, c in critics.items()
        },
    }
    for split, df in data_by_split.items():
        check_frame(df, f"split {split!r}")
        entry: dict = {"rows": int(len(df)), "feasible_rows": int((df["feasible"] == 1).sum())}
        for s in specs:
            entry[s.short] = _evaluate(s, critics[s.short], df, threshold)
        report["splits"][split] = entry
    report["targets"] = _targets(report["splits"])
    return report


def _evaluate(spec: CriticSpec, critic, df: pd.DataFrame, threshold: float) -> dict:
    """One critic's metrics on one split, on its rows."""
    if spec.output == "p_feasible":
        return evaluate_feasibility(critic, df, threshold)
    feasible = df[df["feasible"] == 1]
    res = evaluate_regressor(critic, feasible if spec.rows == "feasible" else df)
    if spec.rows == "all":
        res["feasible_rows"] = evaluate_regressor(critic, feasible)
    return res


def _targets(splits: dict) -> dict:
    out = {}
    for split in ("novel_scenes", "novel_tasks"):
        acc = splits.get(split, {}).get(CRITICS["feasibility"].short, {}).get("accuracy")
        if acc is not None:
            out[f"cf_accuracy_{split}"] = {
                "value": acc,
                "target": TARGETS["cf_accuracy"],
                "met": acc >= TARGETS["cf_accuracy"],
            }
    for split, entry in splits.items():
        rho = entry.get(CRITICS["quality"].short, {}).get("spearman")
        if rho is not None and split != "train":
            out[f"cq_spearman_{split}"] = {
                "value": rho,
                "target": TARGETS["cq_spearman"],
                "met": rho >= TARGETS["cq_spearman"],
            }
    return out
