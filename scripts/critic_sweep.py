"""Critic training settings measured on validation (issue 32): train one critic with params overrides on
data/critic_data, score the synthesized validation rows with the scorer the agents load (params
`critics.scoring`: int8 by default), and write rows, rows per second, minutes and the metrics to
reports/experiments/critic_training/<label>.json. Validation only: no test row is read.

  python scripts/critic_sweep.py LABEL KIND [--data DIR] [--keep DIR] [key=value ...]
  python scripts/critic_sweep.py cf_frozen2 feasibility frozen_layers=2
  --data DIR: train on DIR/train.parquet (validation: DIR/validation.parquet) instead of data/critic_data;
  --keep DIR: save the trained critic there (to run the agents with it), not in a temporary directory.
  python scripts/critic_sweep.py summary          # one table of every result: reports/.../summary.md
KIND: feasibility | quality | dgap. Values are parsed as YAML (2, 0.5, null, true).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import yaml

OUT = Path("reports/experiments/critic_training")
DATA = Path("data/critic_data")


def run(label: str, kind: str, overrides: list[str], data: Path = DATA, keep: Path | None = None) -> dict:
    from pipeline.config import load_params
    from pipeline.critics.evaluation import evaluate_feasibility, evaluate_regressor
    from pipeline.critics.training import load_critic_data, train_critic
    from pipeline.critics.scorer import load_critic_from_params

    p = load_params("params.yaml")
    changes = {}
    for item in overrides:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"override {item!r}: expected key=value")
        changes[key] = yaml.safe_load(value)
    base = p.critics.train_params(kind)
    unknown = sorted(set(changes) - set(type(base).model_fields))
    if unknown:
        raise SystemExit(f"unknown critic params {unknown}; known: {sorted(type(base).model_fields)}")
    params = type(base).model_validate({**base.model_dump(), **changes})
    train = load_critic_data(data / "train.parquet")
    val = load_critic_data(data / "validation.parquet")
    with tempfile.TemporaryDirectory(prefix=f"sweep-{label}-") as tmp:
        model_dir = keep or Path(tmp) / "critic"
        t0 = time.time()
        meta = train_critic(kind, train, val, params, model_dir)
        wall = time.time() - t0
        critic = load_critic_from_params(model_dir, p.critics.scoring)
        if kind == "feasibility":
            metrics = evaluate_feasibility(critic, val)
        else:
            metrics = evaluate_regressor(critic, val[val["feasible"] == 1] if kind == "quality" else val)
    result = {
        "label": label,
        "kind": kind,
        "overrides": changes,
        "data": str(data),
        "train_rows": meta["train_rows"],
        "train_seconds": meta["train_seconds"],
        "wall_minutes": round(wall / 60, 2),  # training with the frozen layers' pass, loading and saving
        "rows_per_s": meta["train_examples_per_s"],
        "validation": metrics,
        "scoring": p.critics.scoring.model_dump(),
    }
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / f"{label}.json").write_text(json.dumps(result, indent=2, sort_keys=True) + "\n")
    return result


def summary() -> str:
    rows = []
    for f in sorted(OUT.glob("*.json")):
        r = json.loads(f.read_text())
        v = r["validation"]
        if r["kind"] == "feasibility":
            worst = min((g["accuracy"], name) for name, g in v["accuracy_by_perturbation"].items() if g["n"] >= 10)
            quality = f"acc {v['accuracy']:.3f}, worst kind (n>=10) {worst[1]} {worst[0]:.2f}"
        else:
            quality = (
                f"expert_top1 {v['expert_top1']:.3f} ({v['states_ranked']} states), "
                f"within-state Spearman {v['spearman_within_state']:.3f}, mse {v['mse']:.2f}"
            )
        data = "" if r.get("data", str(DATA)) == str(DATA) else f" on {r['data']}"
        rows.append(
            f"| {r['label']} | {r['kind']} | {json.dumps(r['overrides'])}{data} | {r['train_rows']} | "
            f"{r['rows_per_s']:.1f} | {r['wall_minutes']:.1f} | {quality} |"
        )
    text = (
        "# Critic training settings on validation (scripts/critic_sweep.py)\n\n"
        "Each row: one training run on data/critic_data's train rows (or those named after the overrides), "
        "scored on its synthesized validation rows by the online scorer (critics.scoring). "
        "rows/s counts training rows x epochs per second of training.\n\n"
        "| label | critic | overrides | train rows | rows/s | minutes | validation |\n|---|---|---|---|---|---|---|\n"
        + "\n".join(rows)
        + "\n"
    )
    (OUT / "summary.md").write_text(text)
    return text


if __name__ == "__main__":
    if sys.argv[1:] == ["summary"]:
        print(summary())
    elif len(sys.argv) >= 3:
        rest, paths = sys.argv[3:], {}
        for flag in ("--data", "--keep"):
            if flag in rest:
                i = rest.index(flag)
                if i + 1 >= len(rest):
                    sys.exit(f"{flag} needs a directory")
                paths[flag[2:]] = Path(rest[i + 1])
                del rest[i : i + 2]
        r = run(sys.argv[1], sys.argv[2], rest, **paths)
        print(json.dumps({k: r[k] for k in ("label", "train_rows", "rows_per_s", "wall_minutes")}))
    else:
        sys.exit(__doc__)
