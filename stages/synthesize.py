"""DVC stages synthesize / synthesize_test: the tripartite critic data (params `synthesis`).

`python stages/synthesize.py train`: train and validation -> data/critic_data/;
`python stages/synthesize.py test`: the three test splits -> data/critic_test_data/ (a fresh test draw
reruns only this side)."""

import sys

from pipeline.orchestration import run_stage  # first: it sets Prefect's environment before Prefect is imported

from pipeline import paths  # noqa: E402
from pipeline.critics.flow import synthesize_flow  # noqa: E402
from pipeline.tasks.generator import TEST_SPLITS  # noqa: E402

SIDES = {
    "train": ("synthesize", ("train", "validation"), paths.EPISODES, paths.CRITIC_DATA, paths.SYNTHESIS_STATS),
    "test": (
        "synthesize_test",
        TEST_SPLITS,
        paths.TEST_EPISODES,
        paths.CRITIC_TEST_DATA,
        paths.SYNTHESIS_TEST_STATS,
    ),
}

if __name__ == "__main__":
    side = sys.argv[1] if len(sys.argv) == 2 else ""
    if side not in SIDES:
        sys.exit("usage: synthesize.py train|test")
    stage, splits, episodes_dir, out_dir, stats = SIDES[side]
    run_stage(
        stage,
        lambda p: synthesize_flow(p.synthesis, splits, episodes_dir, paths.PLANNER, out_dir, stats),
    )
