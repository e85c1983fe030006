"""PNG plots: SR against tau (validation), and SR per method and split."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402

from pipeline.reports.paper import NAMES, SPLIT_NAMES, SPLITS  # noqa: E402


def plot_sr_vs_tau(curve: pd.DataFrame, path: str | Path) -> None:
    fig, ax = plt.subplots(figsize=(5, 3.4))
    if "method" not in curve:
        curve = curve.assign(method="ddcg")
    for (method, beta), g in curve.groupby(["method", "beta"]):
        g = g.sort_values("tau")
        label = f"DDCG, beta={beta:g}" if method == "ddcg" else f"{method.upper()} (threshold)"
        ax.plot(g["tau"], g["sr"], marker="o", ls="-" if method == "ddcg" else "--", label=label)
    ax.set_xlabel("tau (C_Q threshold; DGAP: its score threshold)")
    ax.set_ylabel("SR on validation (%)")
    ax.set_title("DDCG: success rate against tau")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_sr_by_method(summary: pd.DataFrame, path: str | Path) -> None:
    methods = list(dict.fromkeys(summary.method))
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(methods) + 2), 3.8))
    width = 0.8 / len(SPLITS)
    for k, split in enumerate(SPLITS):
        vals = [summary[(summary.method == m) & (summary.split == split)]["sr"].max() for m in methods]
        ax.bar([i + k * width for i in range(len(methods))], [0 if pd.isna(v) else v for v in vals], width, label=SPLIT_NAMES[split])
    ax.set_xticks([i + width for i in range(len(methods))])
    ax.set_xticklabels([NAMES.get(m, m) for m in methods], rotation=30, ha="right", fontsize=8)
    ax.set_ylabel("SR (%)")
    ax.set_title("Success rate per method and split")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
