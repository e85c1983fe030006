"""Sum the stages' wall times (reports/timings/) into reports/stage_times.md and a bar chart.

Usage: python scripts/stage_times.py [--timings reports/timings] [--out reports]"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline import dvc_stages  # noqa: E402
from pipeline.stage_times import markdown, stage_times  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timings", type=Path, default=Path("reports/timings"))
    ap.add_argument("--out", type=Path, default=Path("reports"))
    args = ap.parse_args()
    order = list(dvc_stages.load("dvc.yaml"))
    times = stage_times(args.timings, order)
    (args.out / "stage_times.md").write_text(markdown(times))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.barh(times["stage"], times["minutes"], color=["tab:orange" if d else "tab:blue" for d in times["fresh_draw"]])
    ax.invert_yaxis()
    ax.set_xlabel("wall minutes on this machine (orange: rerun by a fresh test draw)")
    ax.set_title(f"dvc repro: {times['minutes'].sum():.0f} min of stage time")
    fig.tight_layout()
    fig.savefig(args.out / "plots" / "stage_times.png", dpi=110)
    print(markdown(times))


if __name__ == "__main__":
    main()
