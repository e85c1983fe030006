"""The program writer under other settings, on validation: train one setting, or tabulate the settings run.

`train`: train the writer on the train episodes (one example per episode, or with `--every-state` one per state
of the expert's plan) from scratch or on from the step policy (`--init-from models/planner`), then measure its
greedy programs on the validation episodes as the stage does; writes OUT.json beside the checkpoint OUT.
`expert`: the expert's own programs (the writer's targets) run the same way: what the executor allows.
`summary`: a markdown table of the JSONs in a folder (reports/experiments/program_writer/summary.md).

Usage:
  python scripts/program_writer_sweep.py train --out /tmp/pw/warm6 --epochs 6 --init-from models/planner
  python scripts/program_writer_sweep.py expert --out reports/experiments/program_writer/expert.json
  python scripts/program_writer_sweep.py summary --dir reports/experiments/program_writer
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path.cwd()))

import pipeline.orchestration  # noqa: E402,F401  (first: Prefect's settings before Prefect is imported)

COLUMNS = ("variant", "epochs", "train_examples", "val_loss", "exact_plan_rate", "executable_line_rate", "goal_rate")


def train(args) -> None:
    from pipeline.agents.program_executor import program_metrics
    from pipeline.config import load_params
    from pipeline.planners.program_writer import ProgramWriter, program_example, program_examples, train_program_writer
    from pipeline.tasks.splits import load_split

    params = load_params().planner.program_writer.model_copy(
        update={"epochs": args.epochs, "warm_start": args.init_from is not None}
    )
    train_eps, val_eps = (load_split(f"data/episodes/{s}.parquet") for s in ("train", "validation"))
    examples = [e for ep in train_eps for e in program_examples(ep)] if args.every_state else None
    examples = examples or [program_example(ep) for ep in train_eps]
    val = [program_example(ep) for ep in val_eps]
    meta = train_program_writer(examples, val, params, args.out, init_from=args.init_from)
    result = {
        "variant": args.variant,
        "epochs": args.epochs,
        "train_examples": len(examples),
        "val_loss": meta["val_loss"],
        "train_seconds": meta["train_seconds"],
        **program_metrics(ProgramWriter(args.out), val_eps, val),
    }
    Path(f"{args.out}.json").write_text(json.dumps(result, indent=2) + "\n")
    print(result)


def expert(args) -> None:
    from pipeline.agents.program_executor import executable_lines
    from pipeline.planners.program_writer import program_example, split_program
    from pipeline.tasks.splits import load_split

    val_eps = load_split("data/episodes/validation.parquet")
    runs = [executable_lines(ep, split_program(program_example(ep).target)) for ep in val_eps]
    lines = sum(n for _, n, _ in runs)
    result = {
        "variant": "the expert's own programs (the targets), no writer",
        "episodes": len(val_eps),
        "exact_plan_rate": 1.0,
        "executable_line_rate": round(sum(e for e, _, _ in runs) / lines, 4),
        "goal_rate": round(sum(ok for *_, ok in runs) / len(val_eps), 4),
        "mean_lines": round(lines / len(val_eps), 2),
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(result)


def summary(args) -> None:
    rows = [json.loads(p.read_text()) for p in sorted(Path(args.dir).glob("*.json"))]
    lines = [
        "# The program writer on the 120 validation episodes (greedy programs, ProgPrompt's executor, no assertions)",
        "",
        "| file | " + " | ".join(COLUMNS) + " | train_seconds |",
        "|" + "---|" * (len(COLUMNS) + 2),
    ]
    for p, r in zip(sorted(Path(args.dir).glob("*.json")), rows):
        lines.append(f"| {p.stem} | " + " | ".join(str(r.get(c, "")) for c in (*COLUMNS, "train_seconds")) + " |")
    (Path(args.dir) / "summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--out", required=True)
    t.add_argument("--epochs", type=float, required=True)
    t.add_argument("--init-from", default=None)
    t.add_argument("--every-state", action="store_true")
    t.add_argument("--variant", default="this code")
    e = sub.add_parser("expert")
    e.add_argument("--out", required=True)
    s = sub.add_parser("summary")
    s.add_argument("--dir", required=True)
    args = ap.parse_args()
    {"train": train, "expert": expert, "summary": summary}[args.cmd](args)


if __name__ == "__main__":
    main()
