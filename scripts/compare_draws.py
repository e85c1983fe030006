"""File a second test draw's reports beside the committed ones and compare the two, cell by cell.

A draw is the `reports/` folder of a run with another `episodes.test_seed` (for example a worktree after
`dvc exp run -S episodes.test_seed=<n>`). Its tables, eval metrics and stage timings are copied, unchanged,
to reports/draws/<name>/, and reports/draws/<name>/comparison.md holds both draws' SR side by side with
Fisher's exact test between them, Holm-corrected (pipeline.reports.draws).

Usage: python scripts/compare_draws.py DRAW_REPORTS_DIR --name test_seed_<n> [--committed reports]"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.reports.draws import compare_draws, markdown  # noqa: E402
from pipeline.stage_times import FRESH_DRAW_STAGES  # noqa: E402

COPIED = ("table2.md", "table3.md", "table2.csv", "table3.csv", "eval_metrics.json")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("draw", type=Path, help="the other draw's reports/ folder")
    ap.add_argument("--name", required=True, help="folder name under reports/draws/, e.g. test_seed_20261217")
    ap.add_argument("--committed", type=Path, default=Path("reports"))
    args = ap.parse_args()

    missing = [f for f in COPIED if not (args.draw / f).is_file()]
    if missing:
        sys.exit(f"{args.draw}: not a reports folder of a finished run (missing {', '.join(missing)})")
    out = args.committed / "draws" / args.name
    (out / "timings").mkdir(parents=True, exist_ok=True)
    for f in COPIED:
        shutil.copy2(args.draw / f, out / f)
    for stage in FRESH_DRAW_STAGES:
        src = args.draw / "timings" / f"{stage}.json"
        if src.is_file():
            shutil.copy2(src, out / "timings" / src.name)
    pairs = compare_draws(args.committed, out)
    (out / "comparison.md").write_text(markdown(pairs, "committed draw", args.name))
    print(f"wrote {out}/ ({len(pairs)} cells compared)")


if __name__ == "__main__":
    main()
