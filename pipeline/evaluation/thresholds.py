"""Threshold grids from a critic's own scores: its percentiles on validation candidates, and no threshold.

A hand-set grid can miss where a critic's scores lie (C_Q's sat at 5.6-6.3 under a grid of 4, 6, 8, so its
threshold never rejected). The grid is instead the critic's own score percentiles on the synthesized validation
candidates, scored by the scorer the agents use online (int8 when `critics.scoring.quantize` is on)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

NO_THRESHOLD = 0.0  # every score is clipped to [0, 10] before a threshold is applied (AgentBase._scores)
SCORE_RANGE = (0.0, 10.0)


def threshold_grid(scores, percentiles: list[float]) -> tuple[list[float], dict[str, float]]:
    """(grid, named values): NO_THRESHOLD and the clipped scores' percentiles (linear interpolation), each value
    once, ascending; the names are "none" and "p<percentile>"."""
    scores = np.clip(np.asarray(scores, dtype=float), *SCORE_RANGE)
    if scores.size == 0:
        raise ValueError("no scores to take percentiles of")
    named = {"none": NO_THRESHOLD} | {f"p{p:g}": float(np.percentile(scores, p)) for p in percentiles}
    return sorted(set(named.values())), named


def validation_candidates(critic_data_dir: str | Path) -> pd.DataFrame:
    path = Path(critic_data_dir) / "validation.parquet"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: the validation candidates are missing (run `dvc repro synthesize`)")
    return pd.read_parquet(path, columns=["text", "feasible"])


def critic_grids(critics: dict, candidates: pd.DataFrame, percentiles: list[float]) -> dict[str, dict]:
    """τ's grid from C_Q's scores of the feasible candidates (C_Q judges only what C_F passed), DGAP's from its
    scores of all candidates (it judges everything); each with the percentile values it was made from."""
    out = {}
    for name, critic, texts in (
        ("tau", critics["quality"], candidates.loc[candidates.feasible == 1, "text"]),
        ("dgap_threshold", critics["dgap"], candidates["text"]),
    ):
        grid, named = threshold_grid(critic.score(list(texts)), percentiles)
        out[name] = {"grid": grid, "values": named, "candidates": len(texts)}
    return out
